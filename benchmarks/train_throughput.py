"""WM3C world-model updates/s, factorized vs unfactorized at the same total latent size, side by side.

Rows: preset (``tiny`` with the MLP encoder on 6-dim vectors, ``small`` with its CNN on 64x64
pixels) x variant:
  factorized     the full WM3C model (m = 3 components, token/task conditioning, masks, MINE)
  factorized-nomi the same without the MI estimators (``mutual_information=false``)
  unfactorized   the DreamerV3-like baseline (``factorized=false``: one latent of m x the sizes)

Each update is one world-model step (and one MINE step when MI is on) on a random batch of the
preset's ``batch_size x batch_length``; MI and sparsity terms are active (the step counter is set
past their switches). Target: factorized at most 1.3x the time per update of unfactorized.

    python benchmarks/train_throughput.py [--seconds 10] [--presets tiny small] [--threads 1] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import torch
import torch.nn.functional as F

from agents.wm3c import WorldModel, load_wm3c_config

VARIANTS = {
    "factorized": {},
    "factorized-nomi": {"mutual_information": False},
    "unfactorized": {"factorized": False},
}


def rate(preset: str, overrides: dict, seconds: float, device: str) -> tuple[float, int]:
    """Updates/s of one configuration (after 3 warm-up updates) and its parameter count."""
    extra = {"encoder": "mlp"} if preset == "tiny" else {}
    cfg = load_wm3c_config(preset, {**extra, **overrides, "device": device})
    shape = (6,) if cfg.encoder == "mlp" else (cfg.image_size, cfg.image_size, 3)
    torch.manual_seed(0)
    model = WorldModel(cfg, shape, 4, 18, [3, 3, 3]).to(device)
    opts = model.make_optimizers()
    b, t = cfg.batch_size, cfg.batch_length
    obs = (
        torch.randn(b, t, *shape) if cfg.encoder == "mlp" else torch.randint(0, 256, (b, t, *shape), dtype=torch.uint8)
    )
    is_first = torch.zeros(b, t)
    is_first[:, 0] = 1
    batch = {
        "obs": obs,
        "prev_action": F.one_hot(torch.randint(0, 4, (b, t)), 4).float(),
        "reward": torch.randn(b, t),
        "cont": torch.ones(b, t),
        "is_first": is_first,
        "task": torch.randint(0, 18, (b,)),
        "tokens": torch.randint(0, 3, (b, 3)),
    }
    batch = {k: v.to(device) for k, v in batch.items()}
    model.step.fill_(max(cfg.mine_maximize_after, cfg.mine_minimize_after, cfg.sparsity_warmup // 2) + 1)
    for _ in range(3):
        model.update(batch, opts)
    if device != "cpu":
        torch.cuda.synchronize()
    n, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        model.update(batch, opts)
        n += 1
    if device != "cpu":
        torch.cuda.synchronize()
    return n / (time.perf_counter() - start), sum(p.numel() for p in model.parameters())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--presets", nargs="+", default=["tiny", "small"])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    results = {
        "machine": f"{platform.processor() or platform.machine()}, torch {torch.__version__}",
        "threads": args.threads,
        "device": args.device,
        "rows": [],
    }
    print("| preset | variant | updates/s | s/update | params | time vs unfactorized |")
    print("|---|---|---|---|---|---|")
    for preset in args.presets:
        rows = {name: rate(preset, ov, args.seconds, args.device) for name, ov in VARIANTS.items()}
        base = rows["unfactorized"][0]
        for name, (ups, params) in rows.items():
            ratio = base / ups
            print(f"| {preset} | {name} | {ups:.2f} | {1 / ups:.3f} | {params:,} | {ratio:.2f}x |")
            results["rows"].append(
                {
                    "preset": preset,
                    "variant": name,
                    "updates_per_s": ups,
                    "params": params,
                    "time_ratio_vs_unfactorized": ratio,
                }
            )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=2)


if __name__ == "__main__":
    main()
