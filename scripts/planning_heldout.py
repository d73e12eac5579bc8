"""The held-out comparison of WM3C's policies on CompSynth bound-action control, from its data file.

``docs/agent/planning-heldout.csv`` holds one normalized score (0: random, 1: the planner) per
training seed, process draw, phase (``train`` tasks or ``test``: the unseen recombinations), task
and policy (``actor``: the actor, greedy; ``plan``: ``policy=plan&plan_horizon=6&plan_value=false``;
``constant``: each task's best constant action, the same for every seed). This script prints its
tables as markdown and draws its figure:

    python scripts/planning_heldout.py docs/agent/planning-heldout.csv --figure docs/agent/planning-heldout.png

- Per draw: each policy's mean over seeds and tasks, train / unseen.
- Paired differences between two policies, two ways: over seeds (each seed's mean over draws and
  tasks; a percentile bootstrap over seeds) and over the (seed, draw, task) pairs (a percentile
  bootstrap over pairs, with how many are above and below zero). The pairs of one run share its
  model, so the first is the interval to read; the second says how often a policy is ahead.

``--baseline FILE`` compares WM3C with another file of the same columns
(``docs/agent/token-baseline-heldout.csv``: the DreamerV3-like baseline that reads the same tokens
with one latent): its per-draw table, and WM3C minus it for each policy, paired over the seeds that
both files hold; the figure then shows its bars beside WM3C's. ``--name`` and ``--baseline-name``
say what the two files are when they are not WM3C and the token baseline (two budgets of WM3C's
runs, say: ``--name "24k steps" --baseline-name "12k steps"``).
"""

from __future__ import annotations

import argparse
import csv
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

from compenv.eval.stats import percentile_ci
from compenv.io import check_output, pyplot, write_png

POLICIES = ("actor", "plan", "constant")
PHASES = {"train": "train", "test": "unseen"}
LABELS = {"actor": "the actor (greedy)", "plan": "planning, horizon 6", "constant": "each task's best constant action"}
COMPARISONS = (("plan", "actor"), ("plan", "constant"), ("actor", "constant"))
N_BOOTSTRAP = 10_000
FIELDS = ("seed", "draw", "phase", "task", "policy", "score")


def read_scores(path: str | Path) -> dict[tuple[int, int, str, str], dict[str, float]]:
    """``{(seed, draw, phase, policy): {task: score}}`` from the CSV; every seed must have every
    (draw, phase, policy) cell with the same tasks."""
    cells: dict[tuple[int, int, str, str], dict[str, float]] = defaultdict(dict)
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        if tuple(reader.fieldnames or ()) != FIELDS:
            raise ValueError(f"{path}: the columns must be {','.join(FIELDS)}, got {reader.fieldnames}")
        for row in reader:
            if row["phase"] not in PHASES or row["policy"] not in POLICIES:
                raise ValueError(
                    f"{path}: phase {row['phase']!r} / policy {row['policy']!r}: allowed are "
                    f"{sorted(PHASES)} and {list(POLICIES)}"
                )
            key = (int(row["seed"]), int(row["draw"]), row["phase"], row["policy"])
            if row["task"] in cells[key]:
                raise ValueError(f"{path}: task {row['task']} appears twice in {key}")
            cells[key][row["task"]] = float(row["score"])
    seeds, draws = _axes(cells)
    for s in seeds:
        for d in draws:
            for ph in PHASES:
                tasks = {p: set(cells.get((s, d, ph, p), {})) for p in POLICIES}
                if len({frozenset(t) for t in tasks.values()}) != 1 or not tasks["actor"]:
                    raise ValueError(f"{path}: seed {s}, draw {d}, {ph}: the policies' tasks differ or are missing")
    return dict(cells)


def _axes(cells) -> tuple[list[int], list[int]]:
    return sorted({k[0] for k in cells}), sorted({k[1] for k in cells})


def _mean(cells, seed: int, draw: int, phase: str, policy: str) -> float:
    return float(np.mean(list(cells[seed, draw, phase, policy].values())))


def per_draw(cells) -> dict[int, dict[str, dict[str, float]]]:
    """``{draw: {policy: {phase: mean over seeds of the mean over tasks}}}``."""
    seeds, draws = _axes(cells)
    return {
        d: {p: {ph: float(np.mean([_mean(cells, s, d, ph, p) for s in seeds])) for ph in PHASES} for p in POLICIES}
        for d in draws
    }


def _bootstrap(values: np.ndarray, rng: np.random.Generator) -> tuple[float, float]:
    """The 95% percentile interval of the mean of ``values`` (resampled whole, ``N_BOOTSTRAP`` times)."""
    idx = rng.integers(0, len(values), (N_BOOTSTRAP, len(values)))
    return percentile_ci(values[idx].mean(axis=1))


def difference(cells, a: str, b: str, phase: str, *, seed: int = 0, against=None) -> dict:
    """``a - b`` on ``phase``: over seeds (each seed's mean over draws and tasks) and over pairs.

    ``b`` is read from ``against`` (another agent's cells) when given, else from ``cells``; the
    seeds are those that both hold, on the same draws and tasks.
    """
    other = cells if against is None else against
    seeds = sorted(set(_axes(cells)[0]) & set(_axes(other)[0]))
    draws = _axes(cells)[1]
    if not seeds or draws != _axes(other)[1]:
        raise ValueError(f"no seeds in common, or other draws: {_axes(cells)} against {_axes(other)}")
    for s in seeds:
        for d in draws:
            if cells[s, d, phase, a].keys() != other[s, d, phase, b].keys():
                raise ValueError(f"seed {s}, draw {d}, {phase}: the two files' tasks differ")
    rng = np.random.default_rng(seed)
    gap = {s: [_mean(cells, s, d, phase, a) - _mean(other, s, d, phase, b) for d in draws] for s in seeds}
    per_seed = np.array([np.mean(gap[s]) for s in seeds])
    pairs = np.array(
        [
            cells[s, d, phase, a][t] - other[s, d, phase, b][t]
            for s in seeds
            for d in draws
            for t in cells[s, d, phase, a]
        ]
    )
    return {
        "per_seed": dict(zip(seeds, per_seed.tolist(), strict=True)),
        "mean": float(per_seed.mean()),
        "ci_seeds": _bootstrap(per_seed, rng),
        "pairs": len(pairs),
        "ci_pairs": _bootstrap(pairs, rng),
        "above": int((pairs > 1e-12).sum()),
        "below": int((pairs < -1e-12).sum()),
    }


def _draw_table(cells) -> list[str]:
    seeds, draws = _axes(cells)
    lines = [f"Seeds {', '.join(map(str, seeds))}; train / unseen, mean over seeds and tasks.", ""]
    lines += ["| draw | " + " | ".join(POLICIES) + " |", "|---|" + "---|" * len(POLICIES)]
    table = per_draw(cells)
    for d in draws:
        lines.append(
            f"| {d} | " + " | ".join(" / ".join(f"{table[d][p][ph]:.3f}" for ph in PHASES) for p in POLICIES) + " |"
        )
    means = {p: " / ".join(f"{np.mean([table[d][p][ph] for d in draws]):.3f}" for ph in PHASES) for p in POLICIES}
    return lines + ["| mean | " + " | ".join(means[p] for p in POLICIES) + " |", ""]


def _difference_rows(cells, comparisons, against=None) -> list[str]:
    lines = ["| difference | phase | over seeds: mean [95% CI] | per seed | over (seed, draw, task) pairs |"]
    lines += ["|---|---|---|---|---|"]
    for name, a, b in comparisons:
        for ph, label in PHASES.items():
            r = difference(cells, a, b, ph, against=against)
            lo, hi = r["ci_seeds"]
            plo, phi = r["ci_pairs"]
            per = ", ".join(f"{v:+.3f}" for v in r["per_seed"].values())
            lines.append(
                f"| {name} | {label} | {r['mean']:+.3f} [{lo:+.3f}, {hi:+.3f}] | {per} | "
                f"[{plo:+.3f}, {phi:+.3f}]; above on {r['above']} of {r['pairs']}, below on {r['below']} |"
            )
    return lines


#: the names of the two files of a comparison, by default: WM3C's and the token baseline's
NAMES = ("WM3C", "the baseline")


def markdown(cells, baseline=None, names: tuple[str, str] = NAMES) -> str:
    """The tables of one file; with ``baseline`` (another file's cells), its table and the
    differences ``names[0]`` minus ``names[1]``, policy by policy, over the seeds that both hold."""
    ours, theirs = names
    lines = _draw_table(cells) + _difference_rows(cells, [(f"{a} - {b}", a, b) for a, b in COMPARISONS])
    if baseline is not None:
        seeds = sorted(set(_axes(cells)[0]) & set(_axes(baseline)[0]))
        lines += ["", f"{theirs[0].upper()}{theirs[1:]}:", "", *_draw_table(baseline)]
        lines += [f"{ours} minus {theirs}, paired over seeds {', '.join(map(str, seeds))}:", ""]
        short = theirs.removeprefix("the ")
        rows = [(f"{p}: {ours} - {short}", p, p) for p in ("actor", "plan")]
        lines += _difference_rows(cells, rows, baseline)
    return "\n".join(lines) + "\n"


def figure(cells, out: str | Path, baseline=None, names: tuple[str, str] = NAMES) -> Path:
    """Per phase, per draw: each policy's mean over seeds (bar) and each seed's mean over tasks (dots);
    with ``baseline``, its actor and plan beside the first file's (hatched bars)."""
    ours, theirs = names
    plt = pyplot()
    seeds, draws = _axes(cells)
    bars = [(cells, p, LABELS[p], f"C{i}", "") for i, p in enumerate(POLICIES)]
    if baseline is not None:
        short = theirs.removeprefix("the ")
        bars[2:2] = [(baseline, p, f"{short}, {LABELS[p]}", f"C{i}", "///") for i, p in enumerate(POLICIES[:2])]
    fig, axes = plt.subplots(1, len(PHASES), figsize=(9 if baseline is None else 11, 3.6), sharey=True)
    width = 0.8 / len(bars)
    for ax, ph in zip(axes, PHASES, strict=True):
        for i, (source, p, label, colour, hatch) in enumerate(bars):
            x = np.arange(len(draws)) + (i - (len(bars) - 1) / 2) * width
            its_seeds = _axes(source)[0]
            per_seed = np.array([[_mean(source, s, d, ph, p) for s in its_seeds] for d in draws])
            ax.bar(x, per_seed.mean(axis=1), width, label=label, color=colour, alpha=0.75, hatch=hatch)
            if p != "constant":  # the constant reference is the same for every seed
                for j in range(len(draws)):
                    ax.plot(np.full(len(its_seeds), x[j]), per_seed[j], "k.", markersize=3)
        ax.axhline(0.0, color="grey", linewidth=0.8)
        ax.axhline(1.0, color="grey", linewidth=0.8, linestyle=":")
        ax.set_xticks(np.arange(len(draws)), [f"draw {d}" for d in draws])
        ax.set_title("train tasks" if ph == "train" else "unseen recombinations (zero-shot)")
    axes[0].set_ylabel("normalized score (0 random, 1 planner)")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(bars), fontsize=8, frameon=False)
    title = f"{ours} on held-out CompSynth draws, seeds {seeds[0]}-{seeds[-1]}: bars over seeds, dots per seed"
    if baseline is not None:
        base_seeds = _axes(baseline)[0]
        title += f"; hatched: {theirs}, seeds {base_seeds[0]}-{base_seeds[-1]}"
    fig.suptitle(title, fontsize=9)
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    return write_png(fig, out, dpi=110)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("csv", help="the data file (docs/agent/planning-heldout.csv)")
    parser.add_argument("--figure", metavar="PNG", help="also draw the figure into this file")
    parser.add_argument("--force", action="store_true", help="replace an existing --figure file")
    parser.add_argument("--baseline", metavar="CSV", help="another data file, compared with the first")
    parser.add_argument("--name", default=NAMES[0], help=f"what the first file holds (default {NAMES[0]!r})")
    parser.add_argument("--baseline-name", default=NAMES[1], help=f"what --baseline holds (default {NAMES[1]!r})")
    args = parser.parse_args(argv)
    names = (args.name, args.baseline_name)
    try:
        if args.figure:
            check_output(args.figure, folder=False, force=args.force, option="--figure")
        cells = read_scores(args.csv)
        baseline = None if args.baseline is None else read_scores(args.baseline)
        text = markdown(cells, baseline, names)
    except (OSError, ValueError) as e:
        print(f"planning_heldout: {e}", file=sys.stderr)
        return 2
    print(text, end="")
    if args.figure:
        print(f"wrote {figure(cells, args.figure, baseline, names)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
