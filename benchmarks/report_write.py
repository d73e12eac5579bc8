"""Time ``write_report`` on a 2-seed, 27-task report: this tree's code against another commit's, side by side.

The report is synthetic but real in shape: the 27 tasks of the ``wm3c`` split (18 train, 9 test),
two training runs evaluated with two seeds each, 10 episodes per (run, seed, task), scored by
success (so the per-task CIs are bootstrapped over runs). Each side runs in its own process (a
fresh interpreter, matplotlib imported before timing starts), alternating, ``--repeats`` times;
the best CPU time (``time.process_time``: less moved by other work on the machine than wall
time) of each side is compared. ``--base`` names the commit whose ``compenv/`` is the old
code (extracted with ``git archive`` into a temporary folder; default ``main``).

    .venv/bin/python benchmarks/report_write.py --repeats 3
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from base_tree import extract_tree  # the script's folder is on sys.path

ROOT = Path(__file__).resolve().parents[1]

#: Run in the timed process: read the report, write it ``reps`` times, print the CPU seconds of each write:
#: ``write_report`` whole (markdown, JSON, PNGs), and its text files alone (JSON and markdown, no PNG).
TIMER = """
import json, sys, tempfile, time
import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot  # noqa: F401 - imported before timing
import scipy.stats  # noqa: F401 - imported before timing
from compenv.eval.plots import markdown, write_report
from compenv.eval.report import Report
report_path, reps = sys.argv[1], int(sys.argv[2])
Report.from_json(report_path).per_task()  # warm-up: lazy imports
times = {"write_report": [], "text files": []}
for _ in range(reps):
    with tempfile.TemporaryDirectory() as out:
        report = Report.from_json(report_path)  # a fresh report: nothing kept from the last write
        start = time.process_time()
        write_report(report, out)
        times["write_report"].append(time.process_time() - start)
        report = Report.from_json(report_path)
        start = time.process_time()
        report.to_json(out + "/report.json")
        markdown(report, {"tasks": "tasks.png"})
        times["text files"].append(time.process_time() - start)
print(json.dumps(times))
"""


def sample_report_dict(seeds: int = 2, runs: int = 2, episodes: int = 10) -> dict:
    """A report file's content: the ``wm3c`` split's 27 tasks, ``runs`` runs x ``seeds`` seeds x ``episodes``.

    Successes are drawn from fixed generators (each task its own rate), so the report is the same
    on every machine.
    """
    import numpy as np

    import compenv

    split = compenv.load_split("wm3c")
    specs = split.tasks(None)
    rng = np.random.default_rng(7)
    rates = rng.uniform(0.05, 0.95, size=len(specs))
    records = []
    for r in range(runs):
        for seed in range(seeds):
            for spec, rate in zip(specs, rates, strict=True):
                for ep in range(episodes):
                    success = bool(rng.random() < rate)
                    records.append(
                        {
                            "task": spec.name,
                            "episode": ep,
                            "seed": seed,
                            "reset_seed": int(rng.integers(0, 2**31)),
                            "success": success,
                            "episode_return": float(rng.normal(100 * rate, 10)),
                            "length": 250,
                            "first_success_step": int(rng.integers(1, 250)) if success else None,
                            "run": f"run{r}",
                        }
                    )
    return {
        "format": "compenv-report/1",
        "stamp": {"agent": "benchmark", "env_kwargs": {"obs_mode": "state"}, "privileged": False, "seeds": [0, 1]},
        "split": {
            "name": split.name,
            "digest": split.digest,
            "family": split.family,
            "kinds": {s.name: split.kind(s.name) for s in specs},
            "tokens": {s.name: dict(s.tokens) for s in specs},
        },
        "episodes": records,
    }


def _time(code_root: Path, report_path: Path, reps: int) -> dict[str, list[float]]:
    env = dict(os.environ, PYTHONPATH=str(code_root), OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    out = subprocess.run(
        [sys.executable, "-c", TIMER, str(report_path), str(reps)],
        env=env,
        capture_output=True,
        text=True,
        check=True,
        cwd=code_root,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--base", default="main", help="the commit of the old code (default: main)")
    parser.add_argument("--repeats", type=int, default=3, help="alternating rounds of each side (default: 3)")
    parser.add_argument("--reps", type=int, default=1, help="writes per process and round (default: 1)")
    args = parser.parse_args()
    if args.repeats < 1 or args.reps < 1:
        parser.error(f"--repeats and --reps must be at least 1, got {args.repeats} and {args.reps}")
    with tempfile.TemporaryDirectory() as tmp:
        old = extract_tree(args.base, Path(tmp) / "old", ("compenv", "task_splits"))
        report_path = Path(tmp) / "report.json"
        report_path.write_text(json.dumps(sample_report_dict()))
        best: dict[str, dict[str, float]] = {"old": {}, "new": {}}
        start_load = os.getloadavg()
        for _ in range(args.repeats):
            for side, root in (("old", old), ("new", ROOT)):
                for what, times in _time(root, report_path, args.reps).items():
                    best[side][what] = min(best[side].get(what, float("inf")), *times)
        load = os.getloadavg()
        print(f"27 tasks x 2 runs x 2 seeds x 10 episodes; CPU seconds, best of {args.repeats}x{args.reps}")
        print(f"load average at start {start_load[0]:.2f}, at end {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
        print(f"{'':14s} {'old (' + args.base + ')':>16s} {'new':>8s} {'old / new':>10s}")
        for what in best["old"]:
            old_s, new_s = best["old"][what], best["new"][what]
            print(f"{what:14s} {old_s:16.3f} {new_s:8.3f} {old_s / new_s:9.2f}x")


if __name__ == "__main__":
    main()
