"""The main job: the scripted expert and a random agent through the evaluation protocol on the
WM3C split (train and test tasks, 64x64 pixels), with the report and plots of each."""

from __future__ import annotations

import time
from pathlib import Path

from compenv.eval.evaluation import evaluate
from compenv.eval.plots import write_report
from compenv.gallery import render_grid
from compenv.tasks.splits import load_split

AGENTS = ("expert", "random")


def main(out_dir: str = "results/demo", episodes: int = 2, split: str = "wm3c") -> int:
    out = Path(out_dir)
    start = time.perf_counter()
    sp = load_split(split)
    grid = render_grid([t.name for t in sp.tasks()], out / f"{sp.name}_tasks.png", size=96, kinds=dict(sp.kinds))
    print(f"wrote {grid}: the {len(sp.train) + len(sp.test)} tasks of split {sp.name!r}, labelled with their kind\n")
    summary = {}
    for agent in AGENTS:
        print(f"== {agent}: {episodes} episodes on each of {len(sp.train)} train and {len(sp.test)} test tasks")
        report = evaluate(agent, sp, phase="all", episodes=episodes, vectorization_mode="async", num_envs=9)
        files = write_report(report, out / agent)
        print(report.table())
        print(f"wrote {files['markdown']} and its plots\n")
        summary[agent] = report.aggregates()
    print(f"{'agent':8s} " + " ".join(f"{g:>14s}" for g in ("train", "recombination", "novel")))
    for agent, agg in summary.items():
        print(f"{agent:8s} " + " ".join(f"{agg[g]['mean']:14.2f}" for g in ("train", "recombination", "novel")))
    print(f"\ndone in {time.perf_counter() - start:.0f}s; open {out / 'expert' / 'report.md'}")
    return 0
