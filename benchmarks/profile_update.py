"""Where one full-agent update's time goes: cProfile of ``OnlineLoop.update()`` per variant, in CPU seconds.

The setup is ``train_throughput.py --agent``'s (Meta-World shapes, a replay of random episodes,
every loss term active). For each variant, ``--updates`` profiled updates after one warm-up; the
table sums the profile's time into the update's parts (replay sample, world-model loss with its
posterior loop, decoders and heads, MINE, the world model's backward and Adam step, imagination,
the actor-critic losses and their backward and steps), in CPU seconds per update, and the
variants side by side. ``--top N`` also prints the N functions of largest cumulative time.

    python benchmarks/profile_update.py [--preset small] [--obs state] [--updates 3] [--top 25]
    python benchmarks/profile_update.py --preset state --variants wm3c wm3c+compiled
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import time

import torch
from train_throughput import AGENT_VARIANTS, agent_loop  # the script's folder is on sys.path

from agents.wm3c.compiled import setup_compile

#: (label, file suffix, function name): cumulative CPU time of these functions per update
PARTS = [
    ("update (all)", "online.py", "update"),
    ("replay sample", "replay.py", "sample"),
    ("world model: loss (forward)", "world_model.py", "loss"),
    ("  observe (posterior loop)", "world_model.py", "observe"),
    ("  features (masks, z)", "world_model.py", "features"),
    ("  MINE bound in the loss", "mine.py", "frozen_bound"),
    ("world model: MINE estimator steps", "mine.py", "estimator_loss"),
    ("behaviour: update", "behavior.py", "update"),
    ("  imagine (no grad)", "behavior.py", "imagine"),
    ("  compiled steps (forward)", "eval_frame.py", "compile_wrapper"),
    ("backward (all losses)", "_tensor.py", "backward"),
    ("optimizer steps (all)", "optimizer.py", "wrapper"),
    ("grad clipping", "clip_grad.py", "clip_grad_norm_"),
]


def profile(preset: str, obs: str, name: str, updates: int, batch: dict) -> tuple[pstats.Stats, float]:
    """``name``: a variant of ``train_throughput.AGENT_VARIANTS``, with ``+compiled`` for its compiled copy."""
    variant = name.removesuffix("+compiled")
    loop, _ = agent_loop(preset, obs, AGENT_VARIANTS[variant], "cpu", batch)
    if name.endswith("+compiled"):
        setup_compile("on", "cpu", [loop.model, loop.behavior])
    start = time.perf_counter()
    loop.update()  # warm-up (and the compilation)
    print(f"{name}: warm-up update {time.perf_counter() - start:.1f} s wall", flush=True)
    prof = cProfile.Profile(time.process_time)
    prof.enable()
    for _ in range(updates):
        loop.update()
    prof.disable()
    stats = pstats.Stats(prof)
    return stats, stats.total_tt / updates


def part_times(stats: pstats.Stats, updates: int) -> dict[str, float]:
    out = {}
    for label, suffix, func in PARTS:
        total = 0.0
        for (filename, _, fname), (_, _, _, ct, callers) in stats.stats.items():
            if fname == func and filename.endswith(suffix):
                # count only calls from outside the function itself (no double counting of recursion)
                total += ct if not any(c[2] == func and c[0] == filename for c in callers) else 0.0
        out[label] = total / updates
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--preset", default="small")
    parser.add_argument("--obs", default="state", choices=("state", "pixels"))
    parser.add_argument("--updates", type=int, default=3)
    parser.add_argument(
        "--variants", nargs="+", default=list(AGENT_VARIANTS), help="variants; VARIANT+compiled for a compiled copy"
    )
    parser.add_argument("--batch", default=None, help="BxT override, e.g. 16x32")
    parser.add_argument("--top", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(1)
    batch = {}
    if args.batch:
        b, t = (int(x) for x in args.batch.split("x"))
        batch = {"batch_size": b, "batch_length": t}
    parts, totals = {}, {}
    for name in args.variants:
        stats, total = profile(args.preset, args.obs, name, args.updates, batch)
        parts[name], totals[name] = part_times(stats, args.updates), total
        if args.top:
            print(f"--- {name}: top {args.top} by cumulative time ({args.updates} updates)")
            stats.sort_stats("cumulative").print_stats(args.top)
    names = list(parts)
    print(f"CPU seconds per update (cProfile, {args.updates} updates, preset {args.preset}, {args.obs}):")
    print("| part | " + " | ".join(names) + " |")
    print("|---|" + "---|" * len(names))
    for label, *_ in PARTS:
        print(f"| {label} | " + " | ".join(f"{parts[n][label]:.3f}" for n in names) + " |")
    print("| profile total | " + " | ".join(f"{totals[n]:.3f}" for n in names) + " |")


if __name__ == "__main__":
    main()
