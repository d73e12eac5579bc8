"""CompSynth throughput, side by side in one run, on the synthetic split's 24 train tasks.

Rows (transitions/s, one transition = one latent step plus its observation and reward):
  envs       one CompSynth Gymnasium env per task (``gymnasium.make``), stepped one at a time with
             random actions, resetting at the end of each episode
  batch      ``compenv.synthetic.rollouts``: all episodes as one numpy batch, random policy

and the wall time of one ``compenv.block_r2`` call at its default sizes (3 x 3 blocks of the
true latents, fit 2000 / eval 1000, 4 alphas x 3 gammas, 3-fold CV).

Target: batch >= 50x envs.

    python benchmarks/synthetic_throughput.py [--seconds 5] [--episodes 2400] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import gymnasium as gym
import numpy as np

import compenv
from compenv import synthetic


def env_rate(seconds: float, seed: int = 0) -> float:
    """Transitions/s of Gymnasium envs stepped one at a time, round-robin over the train tasks."""
    envs = [gym.make(spec.env_id) for spec in compenv.load_split("synthetic").tasks("train")]
    rng = np.random.default_rng(seed)
    for i, env in enumerate(envs):
        env.reset(seed=seed + i)
    n, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        for env in envs:
            _, _, terminated, truncated, _ = env.step(int(rng.integers(3)))
            if terminated or truncated:
                env.reset()
        n += len(envs)
    rate = n / (time.perf_counter() - start)
    for env in envs:
        env.close()
    return rate


def batch_rate(episodes: int, length: int, repeats: int = 3) -> float:
    """Transitions/s of ``rollouts`` (best of ``repeats``)."""
    synthetic.rollouts(episodes=24, length=length, seed=0)  # warm the process cache
    best = np.inf
    for r in range(repeats):
        start = time.perf_counter()
        synthetic.rollouts(episodes=episodes, length=length, seed=r)
        best = min(best, time.perf_counter() - start)
    return episodes * length / best


def block_r2_seconds() -> tuple[float, compenv.identification.BlockR2]:
    """Wall time of one default-size ``block_r2`` call (true latents against themselves)."""
    blocks = synthetic.rollouts(episodes=240, seed=0).blocks()
    start = time.perf_counter()
    result = compenv.block_r2(blocks, blocks, label="true vs true")
    return time.perf_counter() - start, result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=5.0, help="timed seconds of stepping envs")
    parser.add_argument("--episodes", type=int, default=2400, help="episodes of the batch generator")
    parser.add_argument("--length", type=int, default=synthetic.DEFAULT_LENGTH)
    parser.add_argument("--skip-r2", action="store_true", help="do not time block_r2")
    parser.add_argument("--json", help="also write the numbers to this JSON file")
    args = parser.parse_args()

    print(f"machine: {platform.processor() or platform.machine()}, python {platform.python_version()}")
    envs = env_rate(args.seconds)
    batch = batch_rate(args.episodes, args.length)
    ratio = batch / envs
    print(f"envs   {envs:12,.0f} transitions/s  (Gymnasium envs one at a time)")
    print(f"batch  {batch:12,.0f} transitions/s  ({args.episodes} episodes x {args.length} steps)")
    print(f"ratio  {ratio:12.1f}x  (target >= 50x: {'met' if ratio >= 50 else 'NOT met'})")
    out = {"envs_transitions_per_s": envs, "batch_transitions_per_s": batch, "ratio": ratio}
    if not args.skip_r2:
        seconds, result = block_r2_seconds()
        print(f"block_r2 at default sizes: {seconds:.1f} s (fit {result.fit_size}, eval {result.eval_size})")
        print(result)
        out.update(block_r2_seconds=seconds, off_diagonal_max=result.off_diagonal_max)
    if args.json:
        from compenv.io import atomic_write_text

        atomic_write_text(args.json, json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
