"""Recording speed and size of offline datasets (``compenv dataset record``), side by side in one run.

For each observation mode (pixels at 64x64, state), the scripted expert plays the same episodes of
the same tasks twice: ``plain`` steps the envs alone (the cost of the episodes themselves), ``record``
records them as a Minari dataset (``compenv.datasets.record``: Minari's DataCollector, raw uint8
frames, hdf5). Each is timed twice, in the order plain, record, record, plain, after a warm-up
episode. Printed: agent steps/s of both (envs made inside the timing in both), the ratio
record / plain, and the dataset's bytes on disk per step.

    python benchmarks/dataset_record.py [--split wm3c] [--tasks door-close,window-close] [--episodes 1]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

import compenv
import compenv.datasets as datasets
from compenv.eval.loop import episode_seed


def plain(split: compenv.Split, tasks: list[str], episodes: int, obs_mode: str, size: int) -> tuple[int, float]:
    """The expert's episodes without recording: ``(steps, seconds)``, the same reset seeds as ``record``."""
    expert, steps = compenv.ExpertAgent(), 0
    start = time.perf_counter()
    for task in tasks:
        env = compenv.make(task, obs_mode=obs_mode, size=size, privileged=True)
        try:
            for i in range(episodes):
                expert.reset(task)
                obs, info = env.reset(seed=episode_seed(split.digest, f"dataset|{task}", i, 0))
                done = False
                while not done:
                    obs, _, terminated, truncated, info = env.step(np.asarray(expert.act(obs, info), np.float32))
                    steps += 1
                    done = terminated or truncated
        finally:
            env.close()
    return steps, time.perf_counter() - start


def recorded(
    split: compenv.Split, tasks: list[str], episodes: int, obs_mode: str, size: int, folder: Path
) -> tuple[int, float, int]:
    """The same episodes recorded: ``(steps, seconds, bytes on disk)``."""
    out = folder / obs_mode
    start = time.perf_counter()
    datasets.record(
        "expert", split.name, out=out, tasks=tasks, episodes=episodes, obs_mode=obs_mode, size=size, progress=False
    )
    seconds = time.perf_counter() - start
    info = datasets.summary(datasets.load(out))
    return info["steps"], seconds, info["bytes"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--split", default="wm3c", help="split whose train tasks are recorded (default wm3c)")
    parser.add_argument("--tasks", default="door-close,window-close", help="train tasks recorded, comma-separated")
    parser.add_argument("--episodes", type=int, default=1, help="episodes per task (250 steps each)")
    parser.add_argument("--size", type=int, default=64, help="frame size of the pixels rows")
    parser.add_argument("--json", help="also write the results here")
    args = parser.parse_args()
    tasks = [t.strip() for t in args.tasks.split(",") if t.strip()]
    load_before = os.getloadavg()
    rows = []
    split = compenv.load_split(args.split)
    with tempfile.TemporaryDirectory() as tmp:
        for obs_mode in ("pixels", "state"):
            plain(split, tasks[:1], 1, obs_mode, args.size)  # warm-up: the renderer, the scripted policies
            # in the order plain, record, record, plain, so that a drift of the machine's load weighs on both
            p_steps, p1 = plain(split, tasks, args.episodes, obs_mode, args.size)
            r_steps, r1, size = recorded(split, tasks, args.episodes, obs_mode, args.size, Path(tmp) / "a")
            _, r2, _ = recorded(split, tasks, args.episodes, obs_mode, args.size, Path(tmp) / "b")
            _, p2 = plain(split, tasks, args.episodes, obs_mode, args.size)
            p_seconds, r_seconds = (p1 + p2) / 2, (r1 + r2) / 2
            assert p_steps == r_steps, (p_steps, r_steps)
            rows.append(
                {
                    "obs_mode": obs_mode,
                    "steps": r_steps,
                    "plain_steps_per_s": p_steps / p_seconds,
                    "record_steps_per_s": r_steps / r_seconds,
                    "ratio": (r_steps / r_seconds) / (p_steps / p_seconds),
                    "bytes": size,
                    "bytes_per_step": size / r_steps,
                }
            )
    load_after = os.getloadavg()
    print(f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs; tasks {', '.join(tasks)}")
    print(f"load average {load_before[0]:.1f} at the start, {load_after[0]:.1f} at the end")
    print(f"{'obs':<8} {'steps':>6} {'plain/s':>9} {'record/s':>9} {'ratio':>7} {'bytes/step':>11}")
    for r in rows:
        print(
            f"{r['obs_mode']:<8} {r['steps']:>6} {r['plain_steps_per_s']:>9.1f} {r['record_steps_per_s']:>9.1f} "
            f"{r['ratio']:>6.2f}x {r['bytes_per_step']:>11,.0f}"
        )
    if args.json:
        Path(args.json).write_text(json.dumps({"rows": rows, "load": [load_before, load_after]}, indent=2) + "\n")


if __name__ == "__main__":
    main()
