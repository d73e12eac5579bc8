"""Environment throughput, side by side in one run, at 64x64 on the same tasks.

Configurations (steps/s, where one step = one simulator step plus one rendered frame, so that
every row does the same work per step):
  raw        Meta-World stepping plus its default ``render()`` (Gymnasium's MujocoRenderer)
  standard   CompMW, render_quality="standard" (Meta-World's look), action_repeat=1
  fast       CompMW, render_quality="fast", action_repeat=1
  async2     two CompMW "fast" envs in an AsyncVectorEnv (2 worker processes), action_repeat=1
  fast-ar2   CompMW "fast" with the default action_repeat=2, in agent steps/s (two simulator
             steps, one frame each)

Targets (this 2-core CPU, software OpenGL): fast >= 8x raw, standard >= 0.9x raw, async2 >= 1.6x fast.

    python benchmarks/env_throughput.py [--seconds 8] [--tasks door-open drawer-close] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

# Raw Meta-World renders through Gymnasium's MujocoRenderer, which reads MUJOCO_GL at import and
# needs it set on a headless machine; CompMW then uses the same backend.
os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym
import numpy as np

import compenv


def _timed(step, seconds: float, warmup: int = 5) -> float:
    for _ in range(warmup):
        step()
    n, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        step()
        n += 1
    return n / (time.perf_counter() - start)


def bench_raw(task: str, seconds: float) -> float:
    import metaworld

    name = compenv.get_task(task).metaworld_name
    env = metaworld.env_dict.ALL_V3_ENVIRONMENTS[name](
        render_mode="rgb_array", camera_name="corner4", width=64, height=64
    )
    env.set_task(metaworld.MT1(name, seed=0).train_tasks[0])
    env.reset()
    rng = np.random.default_rng(0)

    def step():
        if env.curr_path_length >= env.max_path_length:
            env.reset()
        env.step(rng.uniform(-1, 1, 4).astype(np.float32))
        env.render()

    try:
        return _timed(step, seconds)
    finally:
        env.close()


def bench_compmw(task: str, seconds: float, **kwargs) -> float:
    env = compenv.make(task, **kwargs)
    env.reset(seed=0)
    rng = np.random.default_rng(0)

    def step():
        _, _, terminated, truncated, _ = env.step(rng.uniform(-1, 1, 4).astype(np.float32))
        if terminated or truncated:
            env.reset()

    try:
        return _timed(step, seconds)
    finally:
        env.close()


def bench_async(tasks: list[str], seconds: float, **kwargs) -> float:
    fns = [lambda t=t: compenv.make(t, **kwargs) for t in tasks]
    vec = gym.vector.AsyncVectorEnv(fns, context="spawn")  # autoreset: episodes restart by themselves
    vec.reset(seed=0)
    rng = np.random.default_rng(0)
    try:
        return len(tasks) * _timed(lambda: vec.step(rng.uniform(-1, 1, (len(tasks), 4)).astype(np.float32)), seconds)
    finally:
        vec.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=8.0, help="timed seconds per configuration and task")
    parser.add_argument("--tasks", nargs="+", default=["door-open", "drawer-close"])
    parser.add_argument("--json", help="also write the numbers to this JSON file")
    args = parser.parse_args()

    rows: dict[str, list[float]] = {k: [] for k in ("raw", "standard", "fast", "fast-ar2")}
    for task in args.tasks:
        rows["raw"].append(bench_raw(task, args.seconds))
        rows["standard"].append(bench_compmw(task, args.seconds, render_quality="standard", action_repeat=1))
        rows["fast"].append(bench_compmw(task, args.seconds, render_quality="fast", action_repeat=1))
        rows["fast-ar2"].append(bench_compmw(task, args.seconds, render_quality="fast"))
        print(f"{task}: " + ", ".join(f"{k} {v[-1]:.1f}" for k, v in rows.items()), flush=True)
    pairs = [args.tasks[i : i + 2] for i in range(0, len(args.tasks) - 1, 2)] or [args.tasks * 2]
    rows["async2"] = [bench_async(p, args.seconds, render_quality="fast", action_repeat=1) / 1 for p in pairs]
    mean = {k: float(np.mean(v)) for k, v in rows.items()}
    ratios = {
        "fast / raw": mean["fast"] / mean["raw"],
        "standard / raw": mean["standard"] / mean["raw"],
        "async2 / fast": mean["async2"] / mean["fast"],
    }
    targets = {"fast / raw": 8.0, "standard / raw": 0.9, "async2 / fast": 1.6}
    print(
        f"\nmachine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"MUJOCO_GL={os.environ.get('MUJOCO_GL')}, tasks {args.tasks}, {args.seconds:.0f}s each\n"
    )
    print("| configuration | steps/s |\n|---|---|")
    for k, v in mean.items():
        print(f"| {k} | {v:.1f} |")
    print("\n| ratio | measured | target |\n|---|---|---|")
    for k, v in ratios.items():
        print(f"| {k} | {v:.2f}x | >= {targets[k]}x {'ok' if v >= targets[k] else 'MISSED'} |")
    if args.json:
        from compenv.io import atomic_write_text

        atomic_write_text(args.json, json.dumps({"steps_per_s": mean, "ratios": ratios, "tasks": args.tasks}, indent=2))


if __name__ == "__main__":
    main()
