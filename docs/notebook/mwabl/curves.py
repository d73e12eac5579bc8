"""The rows' periodic train evaluations as one markdown table: a row per env step, a column pair per run."""
import csv
import sys
from collections import defaultdict

rows = list(csv.DictReader(open(sys.argv[1])))
runs = list(dict.fromkeys(r["agent"] for r in rows))
cell = defaultdict(dict)
for r in rows:
    if r["source"] == "eval" and r["phase"] == "train":
        cell[int(r["step"])][(r["agent"], r["task"])] = float(r["success"])
print("| env steps | " + " | ".join(f"{a}: bp / dc" for a in runs) + " |")
print("|---" * (len(runs) + 1) + "|")
for step in sorted(cell):
    vals = [f"{cell[step].get((a, 'button-press'), float('nan')):.1f} / {cell[step].get((a, 'door-close'), float('nan')):.1f}" for a in runs]
    print(f"| {step:,} | " + " | ".join(vals) + " |")
