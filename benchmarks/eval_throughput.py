"""Evaluation throughput (episodes/s) of the scripted expert on 6 tasks, side by side in one run.

Pixels (64x64, render_quality "fast"), the default action repeat (250 agent steps per episode).
  sync                 all 6 tasks in this process, stepped in lockstep (SyncVectorEnv)
  episodes, 2 workers  vectorization_mode="async", stepping="episodes": 2 worker processes, each
                       running whole tasks (all their episodes) on its own copy of the expert
  lockstep, 2 workers  vectorization_mode="async", stepping="lockstep": chunks of 2 tasks stepped
                       together, one worker process per task (AsyncVectorEnv)
  lockstep, 6 workers  (--all) one worker process per task, all 6 in lockstep
Worker start-up (spawn) is counted: it is part of what an evaluation costs. The parent imports
Meta-World and builds one env before the first timing, so that no mode pays the one-time imports.
Every mode's episode records are checked equal to sync's, to the last digit. CPU seconds per
episode count every process (this one and its ended workers): on a loaded machine they show
what each mode costs whatever share of the CPUs it got.
Target (2-core CPU): episodes with 2 workers at least 1.9x sync.

    python benchmarks/eval_throughput.py [--episodes 4] [--all | --no-lockstep]
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import time

import compenv

TASKS = ["door-open", "drawer-close", "button-press", "window-open", "faucet-close", "handle-press"]
TARGET = 1.9


def cpu_seconds() -> float:
    """CPU seconds (user + system) of this process and of its children that have ended (the workers)."""
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def run(episodes: int, **kwargs) -> tuple[float, float, list]:
    """Episodes/s (wall clock), CPU seconds per episode (all processes) and the records of one evaluation."""
    start, cpu = time.perf_counter(), cpu_seconds()
    report = compenv.evaluate("expert", "wm3c", phase="all", episodes=episodes, progress=False, tasks=TASKS, **kwargs)
    elapsed, cpu = time.perf_counter() - start, cpu_seconds() - cpu
    n = len(report.episodes)
    assert n == len(TASKS) * episodes
    return n / elapsed, cpu / n, report.episodes


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            return next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        return platform.processor() or "unknown CPU"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=4, help="episodes per task (default 4)")
    parser.add_argument("--all", action="store_true", help="also lockstep with one worker per task")
    parser.add_argument("--no-lockstep", action="store_true", help="only sync and episodes (a shorter run)")
    args = parser.parse_args()
    warm = compenv.make(TASKS[0])
    warm.reset(seed=0)
    warm.close()
    load_before = os.getloadavg()
    configs = {
        "sync": {"vectorization_mode": "sync"},
        "episodes, 2 workers": {"vectorization_mode": "async", "stepping": "episodes", "num_envs": 2},
        "lockstep, 2 workers": {"vectorization_mode": "async", "stepping": "lockstep", "num_envs": 2},
    }
    if args.no_lockstep:
        del configs["lockstep, 2 workers"]
    if args.all:
        configs["lockstep, 6 workers"] = {"vectorization_mode": "async", "stepping": "lockstep"}
    rates, cpu, same = {}, {}, {}
    baseline = None
    for name, kwargs in configs.items():
        rates[name], cpu[name], records = run(args.episodes, **kwargs)
        baseline = records if baseline is None else baseline
        same[name] = records == baseline
        print(f"{name}: {rates[name]:.3f} episodes/s, {cpu[name]:.2f} CPU s per episode", flush=True)
    load_after = os.getloadavg()
    print(
        f"{cpu_model()}, {os.cpu_count()} cores, MUJOCO_GL={os.environ.get('MUJOCO_GL')}; expert on {len(TASKS)} "
        f"tasks, {args.episodes} episodes each, pixels 64x64 fast; load average (1, 5, 15 min) "
        f"{', '.join(f'{x:.2f}' for x in load_before)} before, {', '.join(f'{x:.2f}' for x in load_after)} after\n"
    )
    print("| mode | episodes/s | vs sync | CPU s per episode | records equal to sync's |\n|---|---|---|---|---|")
    for name, rate in rates.items():
        equal = "yes" if same[name] else "NO"
        print(f"| {name} | {rate:.3f} | {rate / rates['sync']:.2f}x | {cpu[name]:.2f} | {equal} |")
    ratio = rates["episodes, 2 workers"] / rates["sync"]
    print(
        f"\ntarget episodes with 2 workers >= {TARGET}x sync: {'met' if ratio >= TARGET else 'MISSED'} ({ratio:.2f}x)"
    )
    if not all(same.values()):
        raise SystemExit("some mode's episode records differ from sync's")


if __name__ == "__main__":
    main()
