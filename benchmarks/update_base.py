"""One full-agent WM3C update of this tree against another commit's, eager and compiled, side by side.

The update is ``train_throughput.py --agent``'s (``OnlineLoop.update()`` on Meta-World shapes, a
replay of random episodes, every loss term active), built by each side's own code. Each (side,
``--compile`` mode) runs in its own fresh process (two warm-up updates, which include compiling,
then ``--updates`` timed ones), the four alternating ``--repeats`` times; the median CPU seconds
(``time.process_time``, one thread) of each process's updates is read, and the rounds' best and
median are compared (on a shared machine the median of many rounds is the steadier). ``--base``
names the commit whose ``agents/``, ``compenv/``, ``task_splits/`` and ``benchmarks/`` are the
old code (extracted with ``git archive``; default ``main``).

    .venv/bin/python benchmarks/update_base.py --base main --preset control [--updates 6] [--repeats 8]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from base_tree import extract_tree  # the script's folder is on sys.path

ROOT = Path(__file__).resolve().parents[1]

#: Run in the timed process (its tree first on sys.path): print the median CPU seconds of the updates.
TIMER = """
import json, sys, time
import torch
root, preset, obs, mode, n = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4], int(sys.argv[5])
sys.path[:0] = [root, root + "/benchmarks"]
from train_throughput import agent_loop
from agents.wm3c.compiled import setup_compile
torch.set_num_threads(1)
loop, _ = agent_loop(preset, obs, {}, "cpu")
if mode == "on":
    setup_compile("on", "cpu", [loop.model, loop.behavior])
for _ in range(2):
    loop.update()
times = []
for _ in range(n):
    start = time.process_time()
    loop.update()
    times.append(time.process_time() - start)
print(json.dumps(sorted(times)[len(times) // 2]))
"""


def _time(root: Path, preset: str, obs: str, mode: str, updates: int) -> float:
    env = dict(os.environ, PYTHONPATH=str(root), OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    out = subprocess.run(
        [sys.executable, "-c", TIMER, str(root), preset, obs, mode, str(updates)],
        env=env,
        capture_output=True,
        text=True,
        cwd=root,
    )
    if out.returncode != 0:
        raise SystemExit(f"the {mode} update of {root} failed:\n{out.stderr[-2000:]}")
    return float(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--base", default="main", help="the commit of the old code (default: main)")
    parser.add_argument("--preset", default="control")
    parser.add_argument("--obs", default="state", choices=("state", "pixels"))
    parser.add_argument("--updates", type=int, default=6, help="timed updates per process (median; default: 6)")
    parser.add_argument("--repeats", type=int, default=8, help="alternating rounds of the four (default: 8)")
    args = parser.parse_args()
    if args.repeats < 1 or args.updates < 1:
        parser.error(f"--repeats and --updates must be at least 1, got {args.repeats} and {args.updates}")
    with tempfile.TemporaryDirectory() as tmp:
        old = extract_tree(args.base, Path(tmp) / "old", ("agents", "compenv", "task_splits", "benchmarks"))
        rounds: dict[tuple[str, str], list[float]] = {}
        start_load = os.getloadavg()
        for _ in range(args.repeats):
            for mode in ("off", "on"):
                for side, root in (("old", old), ("new", ROOT)):
                    seconds = _time(root, args.preset, args.obs, mode, args.updates)
                    rounds.setdefault((side, mode), []).append(seconds)
        load = os.getloadavg()
    print(f"preset {args.preset}, {args.obs}; CPU s per update (each round: the median of {args.updates} updates)")
    print(f"load average at start {start_load[0]:.2f}, at end {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    print(json.dumps({f"{side}/{mode}": [round(s, 4) for s in times] for (side, mode), times in rounds.items()}))
    for name, pick in (("best", min), ("median", statistics.median)):
        got = {key: pick(times) for key, times in rounds.items()}
        print(f"\n{name} of {args.repeats} rounds")
        print(f"| --compile | old ({args.base}) | new | old / new |")
        print("|---|---|---|---|")
        for mode in ("off", "on"):
            o, n = got["old", mode], got["new", mode]
            print(f"| {mode} | {o:.3f} | {n:.3f} | {o / n:.2f}x |")
        print(f"new compiled against old eager: {got['old', 'off'] / got['new', 'on']:.2f}x; "
              f"against new eager: {got['new', 'off'] / got['new', 'on']:.2f}x")  # fmt: skip


if __name__ == "__main__":
    main()
