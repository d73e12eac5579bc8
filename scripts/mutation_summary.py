"""Score of a `make mutate` run: counts per status over the selected functions, and each survivor's diff.

Usage: python scripts/mutation_summary.py WORKDIR CONFIG SECONDS PATTERN... (run by scripts/mutate.sh).
Writes WORKDIR/survivors.txt and WORKDIR/score.json; prints the score per module and in all.
"""

from __future__ import annotations

import fnmatch
import json
import subprocess
import sys
from collections import Counter
from pathlib import Path

from compenv.io import atomic_write_text


def main() -> int:
    work, _config, seconds, *patterns = sys.argv[1:]
    work = Path(work)
    mutmut = str(Path(sys.executable).with_name("mutmut"))
    out = subprocess.run([mutmut, "results", "--all", "true"], cwd=work, capture_output=True, text=True, check=True)
    statuses = {}
    for line in out.stdout.splitlines():
        name, sep, status = line.strip().rpartition(": ")
        if sep and any(fnmatch.fnmatch(name, p) for p in patterns):
            statuses[name] = status
    if not statuses:
        print(f"mutate: no mutant results (see {work / 'run.log'})", file=sys.stderr)
        return 1
    by_module: dict[str, Counter] = {}
    for name, status in statuses.items():
        module = name.split(".x")[0]
        by_module.setdefault(module, Counter())[status] += 1
    total = Counter(statuses.values())
    # killed by a test, by a timeout (an infinite loop), or by a crash of the test process
    caught = ("killed", "timeout", "segfault")
    # left out of the score: not run yet, or stopped before a verdict (scripts/mutate_run.py runs them again)
    unfinished = ("not checked", "skipped", "check was interrupted by user", "suspicious")
    tested = sum(n for s, n in total.items() if s not in unfinished)
    killed = sum(total[s] for s in caught)
    # mutants: all in the selected functions; run: those with a verdict; score: killed / run
    lines = [f"{'module':34s} {'mutants':>8s} {'run':>6s} {'killed':>7s} {'survived':>9s} {'score':>6s}"]
    for module, c in sorted(by_module.items()):
        n, k = sum(c.values()), sum(c[s] for s in caught)
        ran = sum(v for s, v in c.items() if s not in unfinished)
        lost = ran - k  # survived or no tests
        lines.append(f"{module:34s} {n:8d} {ran:6d} {k:7d} {lost:9d} {k / ran if ran else 0.0:6.1%}")
    score = killed / tested if tested else 0.0
    lines.append(f"{'all':34s} {len(statuses):8d} {tested:6d} {killed:7d} {tested - killed:9d} {score:6.1%}")
    lines.append(f"statuses: {dict(total)}; {int(seconds)} s")
    summary = "\n".join(lines)
    print(summary)
    survivors = sorted(n for n, s in statuses.items() if s not in caught and s not in unfinished)
    parts = [summary + "\n\n"]
    for name in survivors:
        diff = subprocess.run([mutmut, "show", name], cwd=work, capture_output=True, text=True).stdout
        parts.append(diff.rstrip() + "\n\n")
    atomic_write_text(work / "survivors.txt", "".join(parts))
    atomic_write_text(
        work / "score.json",
        json.dumps(
            {
                "score": score,
                "killed": killed,
                "tested": tested,
                "statuses": dict(total),
                "seconds": int(seconds),
                "survivors": survivors,
            },
            indent=1,
        ),
    )
    print(f"survivors: {work / 'survivors.txt'} ({len(survivors)})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
