"""Offline comparison of `wm3c pretrain` runs (e.g. the CNN and the MAE variant): reconstruction error on
held-out frames and the intervention grid's ``gap_left`` per swapped pair.

Held-out frames: episodes collected as ``pretrain`` does (expert and random alternating, the runs'
train tasks), from another seed than the runs trained on. Each run's world model filters them
(posterior, no sampling) and decodes every frame; the error is the mean squared error of the decoded
pixels in [0, 1], over every pixel of every frame (and the first frame of each episode apart, where
the latent has seen one frame). For an MAE run the MAE's own reconstruction of the unmasked frame
(its features drawn through its decoder) is reported beside it.

    python scripts/compare_encoders.py cnn=runs/pix/cnn-s0 mae=runs/pix/mae-s0 --out compare.json \\
        [--episodes 18] [--length 50] [--seed 1000] [--pairs door-close:faucet-open drawer-open:window-close]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

import compenv
from agents.common import RunDir
from agents.wm3c.config import wm3c_config_from_dict
from agents.wm3c.fit import load_model
from agents.wm3c.intervene import intervene
from agents.wm3c.loop import AGENT
from agents.wm3c.pretrain import collect, model_for, to_sequences
from compenv.io import atomic_write_text, check_output


@torch.no_grad()
def reconstruction(run_dir: str, data: dict[str, np.ndarray]) -> dict[str, float]:
    """Decoded-frame errors of the run's world model on ``data`` (pretrain's episode layout)."""
    run = RunDir.open(run_dir, AGENT)
    cfg = wm3c_config_from_dict(run.config())
    info = json.loads((run.path / "split.json").read_text())
    model, index = model_for(cfg, compenv.load_split(info["split"]))
    step = load_model(run.checkpoint_path, model, cfg)
    model.eval()
    seq = to_sequences(data, index)
    is_first = torch.zeros(seq.obs.shape[:2])
    is_first[:, 0] = 1.0
    post, _ = model.observe(seq.obs, seq.prev_action, is_first, seq.tokens, sample=False)
    decoded = model.decode(post, seq.task)["obs"].float() / 255.0
    truth = seq.obs.float() / 255.0
    err = ((decoded - truth) ** 2).mean((-3, -2, -1))  # (E, T)
    out = {"updates": step, "mse": float(err.mean()), "mse_first_frame": float(err[:, 0].mean())}
    out["mse_after_first"] = float(err[:, 1:].mean())
    if hasattr(model, "mae"):  # the autoencoder alone: the unmasked frame's features through its decoder
        frames = model.mae.render(model.mae.features(seq.obs)).float() / 255.0
        out["mae_autoencoder_mse"] = float(((frames - truth) ** 2).mean())
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("runs", nargs="+", help="LABEL=RUN of `wm3c pretrain` runs")
    parser.add_argument("--out", required=True, help="JSON file (intervention grids are written beside it)")
    parser.add_argument("--episodes", type=int, default=18, help="held-out episodes (default 18: one per task)")
    parser.add_argument("--length", type=int, default=50, help="steps per held-out episode")
    parser.add_argument("--seed", type=int, default=1000, help="seed of the held-out episodes")
    parser.add_argument("--pairs", nargs="*", default=["door-close:faucet-open", "drawer-open:window-close"])
    parser.add_argument("--force", action="store_true")
    args = parser.parse_args()
    check_output(args.out, folder=False, force=args.force)
    runs = dict(item.split("=", 1) for item in args.runs)
    first = RunDir.open(next(iter(runs.values())), AGENT)
    cfg = wm3c_config_from_dict(first.config())
    split = compenv.load_split(json.loads((first.path / "split.json").read_text())["split"])
    data = collect(split.tasks("train"), args.episodes, args.length, cfg.model.image_size, args.seed)
    result = {"heldout": {"episodes": args.episodes, "length": args.length, "seed": args.seed}, "runs": {}}
    for label, path in runs.items():
        row = reconstruction(path, data)
        row["gap_left"] = {}
        for pair in args.pairs:
            a, b = pair.split(":")
            png = Path(args.out).with_name(f"intervene-{label}-{a}-{b}.png")
            row["gap_left"][pair] = intervene(path, a, b, str(png))["gap_left"]
        result["runs"][label] = row
        print(label, json.dumps(row), flush=True)
    atomic_write_text(args.out, json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
