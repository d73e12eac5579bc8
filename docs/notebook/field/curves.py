"""Our single-task curves beside the published ones: a table of success at 100,000 steps and a figure.

    python curves.py rows/*.csv --published published.csv --figure field.png [--runs QUEUE/AGENT-TASK-sS ...]

``rows/*.csv``: ``scripts/metaworld_heldout.py rows`` files of the single-task runs (agent labels
``wm3c`` and ``dv3``), their periodic train evaluations (5 episodes) and the fresh score at the end
(20 episodes). ``published.csv``: nicklashansen/tdmpc2 at ``e9f5932``,
``results/{dreamerv3,tdmpc2,sac}/mw-<task>.csv``, rows up to 200,000 steps (see README.md).
"""

from __future__ import annotations

import argparse
import csv
from collections import defaultdict

import numpy as np

OURS = {"wm3c": "WM3C (ours)", "dv3": "DreamerV3-like (ours)"}
THEIRS = {"dreamerv3": "DreamerV3 (published)", "tdmpc2": "TD-MPC2 (published)", "sac": "SAC (published)"}
COLOURS = {"wm3c": "tab:red", "dv3": "tab:blue", "dreamerv3": "tab:cyan", "tdmpc2": "tab:green", "sac": "tab:gray"}


def read(paths: list[str], published: str):
    """``curves[(agent, task)][seed][step]`` of the periodic evaluations, ``fresh[(agent, task)][seed]``,
    and ``pub[(algorithm, task)][step]`` as a list over seeds."""
    curves: dict = defaultdict(lambda: defaultdict(dict))
    fresh: dict = defaultdict(dict)
    for path in paths:
        for r in csv.DictReader(open(path)):
            if r["phase"] != "train":
                continue
            key = (r["agent"], r["task"])
            if r["source"] == "eval":
                curves[key][int(r["seed"])][int(r["step"])] = float(r["success"])
            elif r["source"] == "fresh":
                fresh[key][int(r["seed"])] = float(r["success"])
    pub: dict = defaultdict(lambda: defaultdict(list))
    for r in csv.DictReader(open(published)):
        pub[(r["algorithm"], r["task"])][int(r["step"])].append(float(r["success"]))
    return curves, fresh, pub


def first_reach(curve: dict[int, float], level: float = 0.8) -> int | None:
    return next((s for s in sorted(curve) if curve[s] >= level), None)


def table(curves, fresh, pub, step: int = 100_000) -> str:
    tasks = sorted({t for _, t in curves} | {t for _, t in fresh})
    lines = [
        f"| task | agent | seeds | periodic eval at {step:,} (mean [per seed]) | fresh at the end "
        "| first >= 0.8 (per seed) |",
        "|---|---|---|---|---|---|",
    ]
    for task in tasks:
        for agent, label in OURS.items():
            runs = curves.get((agent, task), {})
            if not runs:
                continue
            seeds = sorted(runs)
            at = [runs[s].get(step) for s in seeds]
            cell = "-" if None in at else f"{np.mean(at):.2f} [{', '.join(f'{v:.1f}' for v in at)}]"
            fr = fresh.get((agent, task), {})
            per_seed = ", ".join(f"{fr[s]:.2f}" for s in sorted(fr))
            fcell = f"{np.mean(list(fr.values())):.2f} [{per_seed}]" if fr else "-"
            reach = ", ".join(f"{r:,}" if (r := first_reach(runs[s])) else "never" for s in seeds)
            lines.append(f"| {task} | {label} | {', '.join(map(str, seeds))} | {cell} | {fcell} | {reach} |")
        for alg, label in THEIRS.items():
            vals = pub.get((alg, task), {}).get(step)
            if vals:
                per_seed = ", ".join(f"{v:.2f}" for v in vals)
                lines.append(f"| {task} | {label} | {len(vals)} | {np.mean(vals):.2f} [{per_seed}] | | |")
    return "\n".join(lines)


def figure(curves, fresh, pub, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = sorted({t for _, t in curves})
    fig, axes = plt.subplots(1, len(tasks), figsize=(5.2 * len(tasks), 3.8), squeeze=False)
    for ax, task in zip(axes[0], tasks, strict=True):
        for agent, label in OURS.items():
            runs = curves.get((agent, task), {})
            if not runs:
                continue
            for curve in runs.values():
                xs = sorted(curve)
                ax.plot(xs, [curve[x] for x in xs], color=COLOURS[agent], lw=0.8, alpha=0.35)
            steps = sorted(set.intersection(*(set(c) for c in runs.values())))
            mean = [np.mean([runs[s][x] for s in runs]) for x in steps]
            ax.plot(steps, mean, color=COLOURS[agent], lw=2, label=f"{label}, {len(runs)} seeds")
            fr = fresh.get((agent, task), {})
            if fr:
                last = max(max(c) for c in runs.values())
                ax.plot([last], [np.mean(list(fr.values()))], marker="o", ms=8, color=COLOURS[agent], mfc="white")
        for i, (alg, label) in enumerate(THEIRS.items()):
            pts = pub.get((alg, task), {})
            xs = sorted(pts)
            if not xs:
                continue
            mean = [np.mean(pts[x]) for x in xs]
            lo = [mean[j] - min(pts[x]) for j, x in enumerate(xs)]
            hi = [max(pts[x]) - mean[j] for j, x in enumerate(xs)]
            offset = (i - 1) * 2500  # side by side at the same step
            ax.errorbar(
                np.array(xs) + offset,
                mean,
                yerr=[lo, hi],
                fmt="s--",
                color=COLOURS[alg],
                ms=5,
                lw=1,
                capsize=3,
                label=f"{label}, mean and min-max over seeds",
            )
        ax.set_title(task)
        ax.set_xlabel("agent steps (action repeat 2 on both sides)")
        ax.set_ylim(-0.05, 1.05)
        ax.set_xlim(-5000, 205_000)
        ax.set_xticks(range(0, 200_001, 50_000), ["0", "50k", "100k", "150k", "200k"])
        ax.axvline(100_000, color="black", lw=0.5, ls=":")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("success (ours: 5 episodes; o: 20 fresh)")
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=8, loc="lower center", ncol=min(3, max(2, 2 * len(tasks) - 1)), frameon=False)
    fig.tight_layout(rect=(0, 0.12, 1, 1))
    fig.savefig(path, dpi=110, bbox_inches="tight")


def final_criterion(runs: list[str]) -> str:
    """Success at the episode's last step (the published criterion) beside success at any step, per
    run folder ``AGENT-TASK-sS`` of the queue: its last periodic evaluation and, when the queue's
    ``evals/RUN.json`` is there, the fresh one. Records written before ``final_success`` existed
    have none: such a cell is ``-``."""
    import json
    from pathlib import Path

    def rates(path: Path, task: str) -> tuple[float, float | None]:
        eps = [e for e in json.loads(path.read_text())["episodes"] if e["task"] == task]
        finals = [e.get("final_success") for e in eps]
        final = None if any(f is None for f in finals) else float(np.mean(finals))
        return float(np.mean([bool(e["success"]) for e in eps])), final

    def cell(pair: tuple[float, float | None] | None) -> str:
        if pair is None:
            return "-"
        return f"{pair[0]:.2f} / {'-' if pair[1] is None else f'{pair[1]:.2f}'}"

    lines = [
        "| run | last periodic evaluation (env steps): any step / last step | fresh: any step / last step |",
        "|---|---|---|",
    ]
    for run in map(Path, runs):
        task = run.name.split("-", 1)[1].rsplit("-s", 1)[0]
        periodic = sorted(run.glob("evals/step*-train.json"))
        last = rates(periodic[-1], task) if periodic else None
        step = int(periodic[-1].stem[4:].partition("-")[0]) if periodic else None
        fresh_file = run.parent / "evals" / f"{run.name}.json"
        fresh = rates(fresh_file, task) if fresh_file.exists() else None
        lines.append(f"| {run.name} | {cell(last)} ({step if step is not None else '-'}) | {cell(fresh)} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("rows", nargs="+")
    parser.add_argument("--published", required=True)
    parser.add_argument("--figure")
    parser.add_argument("--step", type=int, default=100_000)
    parser.add_argument("--runs", nargs="*", default=[], help="run folders: also the last-step criterion")
    args = parser.parse_args()
    if args.runs:
        print(final_criterion(args.runs) + "\n")
    curves, fresh, pub = read(args.rows, args.published)
    print(table(curves, fresh, pub, args.step))
    if args.figure:
        figure(curves, fresh, pub, args.figure)


if __name__ == "__main__":
    main()
