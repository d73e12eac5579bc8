"""near-terms.csv per policy: episodes by success and by whether the press term paid, and mean returns."""

import csv
import sys
from collections import defaultdict

rows = list(csv.DictReader(open(sys.argv[1])))
by = defaultdict(list)
for r in rows:
    by[r["policy"]].append(r)
print(
    "| policy (5 episodes) | success, press term paid | success, press term 0 | no success, paid | no success, 0 "
    "| mean return | closest TCP to the button point (m, range) |"
)
print("|---|---|---|---|---|---|---|")
for policy, rs in by.items():
    cell = defaultdict(int)
    for r in rs:
        cell[(r["success"] == "1", float(r["press_term"]) > 0)] += 1
    ret = sum(float(r["return"]) for r in rs) / len(rs)
    d = [float(r["closest_tcp_m"]) for r in rs]
    print(
        f"| {policy} | {cell[(True, True)]} | {cell[(True, False)]} | {cell[(False, True)]} | {cell[(False, False)]} "
        f"| {ret:.0f} | {min(d):.3f}-{max(d):.3f} |"
    )
# the returns of each class over all learned episodes
cls = defaultdict(list)
for r in rows:
    if not r["policy"].startswith("expert"):
        cls[(r["success"] == "1", float(r["press_term"]) > 0)].append(float(r["return"]))
for k, v in sorted(cls.items()):
    print(f"learned, success={k[0]}, press term paid={k[1]}: {len(v)} episodes, return {min(v):.0f}-{max(v):.0f}")
