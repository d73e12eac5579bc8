"""Evaluation throughput (episodes/s) of the scripted expert on 6 tasks, sync vs async, side by side.

Pixels (64x64, render_quality "fast"), the default action repeat (250 agent steps per episode).
  sync       all 6 tasks in one process (SyncVectorEnv)
  async-2    2 worker processes at a time (AsyncVectorEnv over chunks of 2 tasks)
  async-6    one worker process per task
Worker start-up (spawn) is counted: it is part of what an evaluation costs.
Target (2-core CPU): async with 2 workers at least 1.6x sync.

    python benchmarks/eval_throughput.py [--episodes 2]
"""

from __future__ import annotations

import argparse
import os
import time

import compenv

TASKS = ["door-open", "drawer-close", "button-press", "window-open", "faucet-close", "handle-press"]


def run(mode: str, num_envs: int, episodes: int) -> float:
    start = time.perf_counter()
    report = compenv.evaluate(
        "expert",
        "wm3c",
        phase="all",
        episodes=episodes,
        vectorization_mode=mode,
        num_envs=num_envs,
        progress=False,
        tasks=TASKS,
    )
    elapsed = time.perf_counter() - start
    assert len(report.episodes) == len(TASKS) * episodes
    return len(report.episodes) / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=2, help="episodes per task (default 2)")
    args = parser.parse_args()
    rates = {
        "sync": run("sync", len(TASKS), args.episodes),
        "async-2": run("async", 2, args.episodes),
        "async-6": run("async", len(TASKS), args.episodes),
    }
    print(
        f"{os.cpu_count()} cores, MUJOCO_GL={os.environ.get('MUJOCO_GL')}, expert on {len(TASKS)} tasks, "
        f"{args.episodes} episodes each, pixels 64x64 fast\n"
    )
    print("| mode | episodes/s | vs sync |\n|---|---|---|")
    for mode, rate in rates.items():
        print(f"| {mode} | {rate:.3f} | {rate / rates['sync']:.2f}x |")
    verdict = "ok" if rates["async-2"] / rates["sync"] >= 1.6 else "MISSED"
    print(f"\ntarget async-2 >= 1.6x sync: {verdict}")


if __name__ == "__main__":
    main()
