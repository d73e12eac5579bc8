"""The fan-out of ``compenv experiment``: N independent tiny jobs as Ray tasks vs one after another.

Each job is real suite work: ``compenv.evaluate`` of the random agent on CompSynth tasks (CPU-bound
Python and NumPy, about a second). Measured side by side in one run, on the same jobs:

- ``sequential``: the N jobs one after another in this process;
- ``ray (cold)``: the N jobs as Ray tasks (``num_cpus=1`` each) right after ``ray.init``: worker
  processes start and import the suite inside the measurement, as in an experiment's first jobs;
- ``ray (warm)``: the same N tasks again on the started workers;
- ``pool``: the same N jobs in a ``ProcessPoolExecutor`` of ``--cpus`` warm processes: what the
  machine's free cores allow with no scheduler at all (on a loaded machine, the bound Ray is
  measured against);
- Ray's start-up (``ray.init`` of a local Ray with ``--cpus`` CPUs, no dashboard) and shut-down;
- per-task overhead: M no-op tasks submitted at once (wall / M), and one round trip (submit + get).

Sequential, pool and warm Ray runs are repeated ``--repeats`` times, interleaved, and their medians
reported. Prints every number and the speed-ups (sequential wall / other wall); ``--json`` writes
them too.

    .venv/bin/python benchmarks/experiment_fanout.py --jobs 8 --episodes 80 --cpus 2
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from concurrent.futures import ProcessPoolExecutor

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")


def job(index: int, episodes: int) -> float:
    """One tiny job: the random agent on three CompSynth train tasks; returns its mean return."""
    import compenv

    tasks = ["synth-000", "synth-111", "synth-222"]
    report = compenv.evaluate(
        "random", "synthetic", phase="train", tasks=tasks, episodes=episodes, seed=index, progress=False
    )
    return float(sum(e.episode_return for e in report.episodes) / len(report.episodes))


def noop() -> int:
    return 0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--jobs", type=int, default=8, help="independent jobs N (default 8)")
    parser.add_argument("--episodes", type=int, default=80, help="episodes per task of each job (default 80)")
    parser.add_argument("--cpus", type=int, default=2, help="CPUs of the local Ray (default 2)")
    parser.add_argument("--repeats", type=int, default=3, help="interleaved repeats of the warm ways (default 3)")
    parser.add_argument("--noops", type=int, default=200, help="no-op tasks for the per-task overhead (default 200)")
    parser.add_argument("--json", help="also write the numbers to this file")
    args = parser.parse_args()

    import ray

    load0 = os.getloadavg()
    job(0, 2)  # imports and the first env out of the way, so the sequential number is of work only
    pool = ProcessPoolExecutor(args.cpus)
    list(pool.map(job, range(args.cpus), [2] * args.cpus))  # the pool's processes started and warm

    t = time.perf_counter()
    ray.init(num_cpus=args.cpus, include_dashboard=False, logging_level="ERROR", log_to_driver=False)
    t_init = time.perf_counter() - t
    remote = ray.remote(num_cpus=1)(job)
    t = time.perf_counter()
    cold = ray.get([remote.remote(i, args.episodes) for i in range(args.jobs)])
    t_cold = time.perf_counter() - t

    def sequential() -> list[float]:
        return [job(i, args.episodes) for i in range(args.jobs)]

    def in_pool() -> list[float]:
        return list(pool.map(job, range(args.jobs), [args.episodes] * args.jobs))

    def on_ray() -> list[float]:
        return ray.get([remote.remote(i, args.episodes) for i in range(args.jobs)])

    # the three ways, interleaved (each repeat in another order), so that a change of the machine's
    # load reaches all three alike; the median of the repeats is reported
    times: dict[str, list[float]] = {"sequential": [], "pool": [], "ray": []}
    ways = {"sequential": sequential, "pool": in_pool, "ray": on_ray}
    results = {}
    for r in range(args.repeats):
        order = list(ways)[r % 3 :] + list(ways)[: r % 3]
        for name in order:
            t = time.perf_counter()
            results[name] = ways[name]()
            times[name].append(time.perf_counter() - t)
    pool.shutdown()
    assert cold == results["ray"] == results["pool"] == results["sequential"], "the ways returned other results"
    t_seq, t_pool, t_warm = (statistics.median(times[k]) for k in ("sequential", "pool", "ray"))

    empty = ray.remote(num_cpus=1)(noop)
    ray.get([empty.remote() for _ in range(20)])  # warm
    t = time.perf_counter()
    ray.get([empty.remote() for _ in range(args.noops)])
    t_noops = time.perf_counter() - t
    trips = []
    for _ in range(20):
        t = time.perf_counter()
        ray.get(empty.remote())
        trips.append(time.perf_counter() - t)
    t = time.perf_counter()
    ray.shutdown()
    t_shutdown = time.perf_counter() - t
    load1 = os.getloadavg()

    numbers = {
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
        f"Python {platform.python_version()}, ray {ray.__version__}",
        "load_average_start": load0,
        "load_average_end": load1,
        "jobs": args.jobs,
        "episodes_per_task": args.episodes,
        "ray_cpus": args.cpus,
        "sequential_s": t_seq,
        "sequential_per_job_s": t_seq / args.jobs,
        "ray_init_s": t_init,
        "ray_cold_s": t_cold,
        "ray_warm_s": t_warm,
        "pool_s": t_pool,
        "repeats": times,
        "speedup_cold": t_seq / t_cold,
        "speedup_warm": t_seq / t_warm,
        "speedup_pool": t_seq / t_pool,
        "noop_tasks": args.noops,
        "per_task_overhead_ms": 1000 * t_noops / args.noops,
        "round_trip_ms": 1000 * sorted(trips)[len(trips) // 2],
        "ray_shutdown_s": t_shutdown,
    }
    print(f"{numbers['machine']}; load average {load0[0]:.2f} -> {load1[0]:.2f}")
    print(f"{args.jobs} jobs x {args.episodes} episodes x 3 tasks (random agent, CompSynth)")
    print(f"  sequential, one process: {t_seq:7.2f} s  ({t_seq / args.jobs:.2f} s per job)")
    print(
        f"  ray, {args.cpus} CPUs, cold:       {t_cold:7.2f} s  speed-up {t_seq / t_cold:.2f}x "
        "(worker start-up included)"
    )
    print(f"  ray, {args.cpus} CPUs, warm:       {t_warm:7.2f} s  speed-up {t_seq / t_warm:.2f}x")
    print(f"  process pool of {args.cpus}:        {t_pool:7.2f} s  speed-up {t_seq / t_pool:.2f}x (no Ray: the bound)")
    print(
        f"  (medians of {args.repeats} interleaved repeats; all: "
        + ", ".join(f"{k} " + "/".join(f"{v:.2f}" for v in vs) for k, vs in times.items())
        + ")"
    )
    print(f"  ray.init {t_init:.2f} s, ray.shutdown {t_shutdown:.2f} s")
    print(
        f"  per-task overhead: {numbers['per_task_overhead_ms']:.2f} ms ({args.noops} no-op tasks at once), "
        f"round trip {numbers['round_trip_ms']:.2f} ms (median of 20)"
    )
    if args.json:
        from compenv.io import atomic_write_text

        atomic_write_text(args.json, json.dumps(numbers, indent=1) + "\n")


if __name__ == "__main__":
    main()
