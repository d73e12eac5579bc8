"""The held-out Meta-World comparison (WM3C against MT-SAC, from state), from its data file.

Two steps, so that each run's numbers can be kept (committed) as soon as it is scored and read only
once every run is in:

    python scripts/metaworld_heldout.py rows --agent wm3c-B --seed 10 --run mw-b-s10 \\
        --fresh evals/mw-b-s10.json --out rows/wm3c-B-s10.csv
    python scripts/metaworld_heldout.py read ALL.csv --agent wm3c-B --baseline mtsac --figure curves.png

``rows`` reads a training run's periodic evaluation reports (``evals/stepN-{train,test}.json``,
written by ``wm3c train`` and ``mtsac train`` alike) and the report of its final checkpoint on
fresh episodes (``compenv eval ... --out FRESH``), and writes one row per (report, task): the
columns of ``FIELDS``, ``source`` ``eval`` (the periodic evaluations) or ``fresh``. ``read`` takes
one file of such rows (any number of agents and seeds) and prints, as markdown:

1. per agent and seed, each train task's success on the fresh episodes, and how many seeds are at
   or above ``--target`` (0.8) on every train task;
2. the env steps of the first periodic evaluation at or above the target, per task (``never``);
3. ``--agent`` minus ``--baseline`` per seed in fresh success (mean over the train tasks), with a
   95% percentile bootstrap interval over the seeds both hold;
4. the mean success on the test tasks at each run's last periodic evaluation.

``--figure`` draws each train task's success over env steps, per agent: each seed a thin line,
their mean a thick one.
"""

from __future__ import annotations

import argparse
import csv
import io
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

from compenv.eval.report import Report
from compenv.eval.stats import percentile_ci
from compenv.io import atomic_write_text, check_output, pyplot, write_png

FIELDS = ("agent", "seed", "source", "step", "phase", "task", "episodes", "success")
SOURCES = ("eval", "fresh")
PHASES = ("train", "test")
N_BOOTSTRAP = 10_000


def run_rows(agent: str, seed: int, run: str | Path, fresh: str | Path, test: str | Path | None = None) -> list[dict]:
    """The rows of one run: every periodic evaluation's per-task success, then the fresh report's.

    ``test``: a report of the test tasks made at the run's end rather than with the periodic ones (MT-SAC's
    ``eval/test.json``), read as the test evaluation at the last periodic step.
    """
    files = []
    for file in (Path(run) / "evals").glob("step*-*.json"):
        step, _, phase = file.stem[4:].partition("-")
        if step.isdigit() and phase in PHASES:
            files.append((int(step), phase, "eval", file))
    if not files:
        raise ValueError(f"run {str(run)!r} has no periodic evaluation reports (evals/stepN-train.json)")
    fresh_report = Report.from_json(fresh)
    last = max(step for step, *_ in files)
    if test is not None:
        if any(step == last and phase == "test" for step, phase, *_ in files):
            raise ValueError(f"run {str(run)!r} has a test evaluation at its last step {last} already; drop --test")
        files.append((last, "test", "eval", Path(test)))
    files.append((last, "train", "fresh", Path(fresh)))
    rows = []
    for step, phase, source, file in sorted(files, key=lambda f: (SOURCES.index(f[2]), f[0], f[1])):
        report = fresh_report if source == "fresh" else Report.from_json(file)
        if report.metric != "success":
            raise ValueError(f"{file}: scored by {report.metric!r}; these tables need success")
        for task, cell in sorted(report.per_task().items()):
            if (cell["kind"] == "train") != (phase == "train"):
                raise ValueError(f"{file}: task {task} is a {cell['kind']} task, read as a {phase} evaluation")
            rows.append(
                dict(
                    zip(FIELDS, (agent, seed, source, step, phase, task, cell["episodes"], cell["score"]), strict=True)
                )
            )
    return rows


def read_rows(path: str | Path) -> list[dict]:
    """The rows of a data file, typed; an unknown column set, source or phase is an error naming it."""
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        if tuple(reader.fieldnames or ()) != FIELDS:
            raise ValueError(f"{path}: the columns must be {','.join(FIELDS)}, got {reader.fieldnames}")
        rows = []
        for row in reader:
            if row["source"] not in SOURCES or row["phase"] not in PHASES:
                raise ValueError(
                    f"{path}: source {row['source']!r} / phase {row['phase']!r}: allowed are {SOURCES} and {PHASES}"
                )
            rows.append(
                {
                    **row,
                    "seed": int(row["seed"]),
                    "step": int(row["step"]),
                    "episodes": int(row["episodes"]),
                    "success": float(row["success"]),
                }
            )
    return rows


def _cells(rows: list[dict]) -> dict:
    """``{agent: {seed: {"fresh": {task: success}, "eval": {phase: {step: {task: success}}}}}}``."""
    out: dict = defaultdict(lambda: defaultdict(lambda: {"fresh": {}, "eval": defaultdict(lambda: defaultdict(dict))}))
    for r in rows:
        cell = out[r["agent"]][r["seed"]]
        if r["source"] == "fresh":
            cell["fresh"][r["task"]] = r["success"]
        else:
            cell["eval"][r["phase"]][r["step"]][r["task"]] = r["success"]
    for agent, seeds in out.items():
        for seed, cell in seeds.items():
            if not cell["fresh"]:
                raise ValueError(f"agent {agent!r}, seed {seed}: no fresh rows (the final checkpoint's report)")
    return out


def first_at(evals: dict, task: str, target: float) -> int | None:
    """The env steps of the first periodic evaluation whose ``task`` success is at or above ``target``."""
    for step in sorted(evals["train"]):
        if evals["train"][step].get(task, -1.0) >= target - 1e-9:
            return step
    return None


def paired(cells: dict, agent: str, baseline: str, seed: int = 0) -> dict:
    """``agent`` minus ``baseline`` in fresh success (mean over the train tasks), per common seed,
    with the 95% percentile bootstrap interval of its mean over those seeds."""
    seeds = sorted(set(cells[agent]) & set(cells[baseline]))
    if not seeds:
        raise ValueError(f"{agent!r} and {baseline!r} share no seed")
    for s in seeds:
        if cells[agent][s]["fresh"].keys() != cells[baseline][s]["fresh"].keys():
            raise ValueError(f"seed {s}: the two agents' fresh reports are of other tasks")
    gap = np.array(
        [
            np.mean(list(cells[agent][s]["fresh"].values())) - np.mean(list(cells[baseline][s]["fresh"].values()))
            for s in seeds
        ]
    )
    idx = np.random.default_rng(seed).integers(0, len(seeds), (N_BOOTSTRAP, len(seeds)))
    return {
        "seeds": seeds,
        "per_seed": gap.tolist(),
        "mean": float(gap.mean()),
        "ci": percentile_ci(gap[idx].mean(axis=1)),
    }


def markdown(rows: list[dict], target: float = 0.8, agent: str | None = None, baseline: str | None = None) -> str:
    """The table of readings 1, 2 and 4 (a row per agent and seed, then each agent's count of seeds at
    the target), and with ``agent`` and ``baseline`` the paired difference of reading 3."""
    cells = _cells(rows)
    lines = [
        f"| agent | seed | fresh success per train task | every train task >= {target} | "
        f"first >= {target} (env steps) | test tasks, last evaluation |",
        "|---|---|---|---|---|---|",
    ]
    for name in sorted(cells):
        held = 0
        for seed in sorted(cells[name]):
            cell = cells[name][seed]
            fresh = cell["fresh"]
            ok = all(v >= target - 1e-9 for v in fresh.values())
            held += ok
            firsts = {t: first_at(cell["eval"], t, target) for t in sorted(fresh)}
            first = ", ".join(f"{t} {'never' if s is None else s}" for t, s in firsts.items())
            tests = cell["eval"]["test"]
            test = (
                f"{np.mean(list(tests[max(tests)].values())):.2f} ({max(tests)}, {len(tests[max(tests)])} tasks)"
                if tests
                else "-"
            )
            per = ", ".join(f"{t} {v:.2f}" for t, v in sorted(fresh.items()))
            lines.append(f"| {name} | {seed} | {per} | {'yes' if ok else 'no'} | {first} | {test} |")
        lines.append(f"| {name} | **{held} of {len(cells[name])} seeds** | | | | |")
    if agent is not None and baseline is not None:
        for who in (agent, baseline):
            if who not in cells:
                raise ValueError(f"agent {who!r} is not in the rows (there: {sorted(cells)})")
        r = paired(cells, agent, baseline)
        lo, hi = r["ci"]
        per = ", ".join(f"{s}: {v:+.3f}" for s, v in zip(r["seeds"], r["per_seed"], strict=True))
        lines += [
            "",
            f"{agent} - {baseline}, fresh success (mean over the train tasks), paired over seeds: "
            f"{r['mean']:+.3f} [{lo:+.3f}, {hi:+.3f}] (95% bootstrap over {len(r['seeds'])} seeds; {per})",
        ]
    return "\n".join(lines) + "\n"


def figure(rows: list[dict], out: str | Path) -> Path:
    """Each train task's success over env steps: a panel per task, a colour per agent (seeds thin, mean thick)."""
    plt = pyplot()
    cells = _cells(rows)
    tasks = sorted({t for seeds in cells.values() for c in seeds.values() for t in c["fresh"]})
    fig, axes = plt.subplots(1, len(tasks), figsize=(4.2 * len(tasks), 3.2), sharey=True, squeeze=False)
    for ax, task in zip(axes[0], tasks, strict=True):
        for i, name in enumerate(sorted(cells)):
            curves = []
            for cell in cells[name].values():
                steps = sorted(s for s, v in cell["eval"]["train"].items() if task in v)
                values = [cell["eval"]["train"][s][task] for s in steps]
                ax.plot(steps, values, color=f"C{i}", lw=0.7, alpha=0.45)
                curves.append(dict(zip(steps, values, strict=True)))
            common = sorted(set.intersection(*(set(c) for c in curves)))
            ax.plot(
                common,
                [np.mean([c[s] for c in curves]) for s in common],
                color=f"C{i}",
                lw=2.2,
                label=f"{name} ({len(curves)} seeds)",
            )
        ax.set_title(task, fontsize=9)
        ax.set_xlabel("env steps (both tasks)")
        ax.set_ylim(-0.04, 1.04)
    axes[0][0].set_ylabel("train success (5 episodes)")
    axes[0][-1].legend(fontsize=7, loc="lower right")
    return write_png(fig, out, dpi=110, bbox_inches="tight")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("rows", help="one run's rows")
    r.add_argument("--agent", required=True, help="the agent's label in the tables (e.g. wm3c-B, mtsac)")
    r.add_argument("--seed", required=True, type=int, help="the run's training seed")
    r.add_argument("--run", required=True, help="the run folder (its evals/ are read)")
    r.add_argument("--fresh", required=True, help="the final checkpoint's report on fresh episodes of the train tasks")
    r.add_argument("--test", help="the test tasks' report made at the run's end (MT-SAC: RUN/eval/test.json)")
    r.add_argument("--out", required=True, type=Path, help="the rows file (CSV), written atomically")
    r.add_argument("--force", action="store_true", help="replace an existing --out file")
    q = sub.add_parser("read", help="the tables (and figure) of a rows file")
    q.add_argument("rows", help="a rows file (CSV of the columns FIELDS; several runs' files in one)")
    q.add_argument("--target", type=float, default=0.8, help="the success that counts as learned (default 0.8)")
    q.add_argument("--agent", help="the agent of the paired difference")
    q.add_argument("--baseline", help="the agent it is paired against")
    q.add_argument("--figure", type=Path, help="write the curves here (PNG)")
    args = p.parse_args(argv)
    try:
        if args.command == "rows":
            check_output(args.out, folder=False, force=args.force)
            buf = io.StringIO()
            writer = csv.DictWriter(buf, FIELDS, lineterminator="\n")
            writer.writeheader()
            rows = run_rows(args.agent, args.seed, args.run, args.fresh, args.test)
            writer.writerows(rows)
            atomic_write_text(args.out, buf.getvalue())
            print(f"wrote {len(rows)} rows to {args.out}")
            return 0
        if (args.agent is None) != (args.baseline is None):
            raise ValueError("--agent and --baseline go together")
        rows = read_rows(args.rows)
        if args.figure is not None:
            check_output(args.figure, folder=False)
        print(markdown(rows, args.target, args.agent, args.baseline), end="")
        if args.figure is not None:
            print(f"wrote {figure(rows, args.figure)}")
    except (ValueError, FileExistsError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
