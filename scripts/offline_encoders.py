"""Offline WM3C CNN (`small`) and WM3C MAE (`small-mae`) on the same collected Meta-World pixel episodes,
trained side by side (one process and one torch thread each, so both see the same load) for the same
wall-clock budget; the runs are `wm3c pretrain` runs, read by scripts/compare_encoders.py.

    python scripts/offline_encoders.py collect OUT [--episodes 72] [--length 100] [--seed 0]
    python scripts/offline_encoders.py side-by-side OUT --seconds 3600 [--run cnn=small] [--run mae=small-mae] \\
        [--set mae:mae_pretrain_updates=600 ...]
    python scripts/offline_encoders.py train OUT LABEL PRESET --seconds S [--set KEY=VALUE ...]   # one of them

``collect`` writes ``OUT/episodes.npz`` as ``wm3c pretrain`` collects (the split's train tasks, scripted
expert and random alternating, seed ``--seed``); ``train`` fits one preset on it until the budget is
spent (the budget counts the MAE-only updates of ``optim.mae_pretrain_updates``) and keeps the last
checkpoint (``run.checkpoint_every`` updates apart); ``side-by-side`` starts one ``train`` per
``--run`` at once and waits for them, each logging to ``OUT/LABEL.log``.
"""

from __future__ import annotations

import argparse
import io
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

import compenv
from agents.wm3c.config import load_wm3c_config, resolve_encoder
from agents.wm3c.fit import RESUMABLE_KEYS, create_run, fit
from agents.wm3c.pretrain import collect, env_facts, model_for, to_sequences
from compenv.io import atomic_write_bytes, atomic_write_text, check_output

SPLIT = "wm3c"


class Budget(Exception):
    """The wall-clock budget is spent."""


def _stop(*_) -> None:
    raise Budget()


def collect_episodes(out: Path, episodes: int, length: int, seed: int) -> None:
    """``OUT/episodes.npz``: the episodes ``wm3c pretrain --seed SEED`` collects (refused if it exists)."""
    target = out / "episodes.npz"
    check_output(str(target), folder=False)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    data = collect(compenv.load_split(SPLIT).tasks("train"), episodes, length, 64, seed)
    buf = io.BytesIO()
    np.savez_compressed(buf, **data, seed=np.asarray(seed))
    atomic_write_bytes(target, buf.getvalue())
    print(f"collected {episodes} x {length} (seed {seed}) in {time.time() - t0:.0f} s: {target}", flush=True)


def train_one(out: Path, label: str, preset: str, seconds: float, sets: list[str]) -> None:
    """Fit ``preset`` on ``OUT/episodes.npz`` for ``seconds`` of wall time, as ``OUT/LABEL-s0``."""
    torch.set_num_threads(1)
    loaded = dict(np.load(out / "episodes.npz"))
    seed = int(loaded.pop("seed", 0))
    data = {k: v for k, v in loaded.items()}
    episodes, length = data["obs"].shape[:2]
    sp = compenv.load_split(SPLIT)
    overrides = [f"seed={seed}", f"episodes={episodes}", f"episode_length={length}", "steps=100000"]
    cfg = load_wm3c_config(preset, [*overrides, "checkpoint_every=5", "log_every=5", *sets])
    cfg = resolve_encoder(cfg, (64, 64, 3))  # as pretrain writes it: the resolved encoder
    torch.manual_seed(cfg.run.seed)
    run = create_run(out / f"{label}-s0", cfg, False, RESUMABLE_KEYS)
    buf = io.BytesIO()
    np.savez_compressed(buf, **data)
    atomic_write_bytes(run.path / "episodes.npz", buf.getvalue())
    model, index = model_for(cfg, sp)
    meta = {"split": sp.name, "task_index": index, "action_repeat": env_facts(sp.train[0])["action_repeat"]}
    atomic_write_text(run.path / "split.json", json.dumps(meta) + "\n")
    start, cpu = time.time(), time.process_time()
    signal.signal(signal.SIGALRM, _stop)
    signal.alarm(int(seconds))
    try:
        fit(model, to_sequences(data, index), cfg, run, progress=False)
    except Budget:
        pass
    signal.alarm(0)
    saved = torch.load(run.checkpoint_path, weights_only=True)["step"] if run.checkpoint_path.exists() else None
    print(
        f"{label} ({preset}): {int(model.step)} updates (checkpointed {saved}) in {time.time() - start:.0f} s wall, "
        f"{time.process_time() - cpu:.0f} s CPU",
        flush=True,
    )


def side_by_side(out: Path, seconds: float, runs: list[str], sets: list[str]) -> None:
    """One ``train`` process per ``LABEL=PRESET`` of ``runs``, all at once; ``sets``: ``LABEL:KEY=VALUE``."""
    if not (out / "episodes.npz").exists():
        raise SystemExit(f"{out / 'episodes.npz'} is missing: run `collect {out}` first")
    procs = []
    for item in runs:
        label, preset = item.split("=", 1)
        mine = [s.split(":", 1)[1] for s in sets if s.split(":", 1)[0] == label]
        check_output(str(out / f"{label}-s0"), folder=True)
        cmd = [sys.executable, __file__, "train", str(out), label, preset, "--seconds", str(seconds)]
        cmd += [arg for s in mine for arg in ("--set", s)]
        log = open(out / f"{label}.log", "w")
        procs.append((label, subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT), log))
        print(f"started {label}: {' '.join(cmd)}", flush=True)
    for label, proc, log in procs:
        rc = proc.wait()
        log.close()
        print(f"{label}: exit {rc}; {(out / f'{label}.log').read_text().strip().splitlines()[-1:]}", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    c = sub.add_parser("collect", help="collect the episodes into OUT/episodes.npz")
    c.add_argument("out", type=Path)
    c.add_argument("--episodes", type=int, default=72)
    c.add_argument("--length", type=int, default=100)
    c.add_argument("--seed", type=int, default=0)
    t = sub.add_parser("train", help="train one preset on OUT/episodes.npz for a wall-clock budget")
    t.add_argument("out", type=Path)
    t.add_argument("label")
    t.add_argument("preset")
    t.add_argument("--seconds", type=float, required=True)
    t.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    s = sub.add_parser("side-by-side", help="train every --run at once, each for --seconds")
    s.add_argument("out", type=Path)
    s.add_argument("--seconds", type=float, required=True)
    s.add_argument("--run", action="append", default=None, metavar="LABEL=PRESET")
    s.add_argument("--set", action="append", default=[], metavar="LABEL:KEY=VALUE")
    args = parser.parse_args()
    if args.command == "collect":
        collect_episodes(args.out, args.episodes, args.length, args.seed)
    elif args.command == "train":
        train_one(args.out, args.label, args.preset, args.seconds, args.set)
    else:
        side_by_side(args.out, args.seconds, args.run or ["cnn=small", "mae=small-mae"], args.set)


if __name__ == "__main__":
    main()
