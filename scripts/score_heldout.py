"""Score one WM3C run on a CompSynth draw as the held-out tables do, and write its rows of their data file.

Each policy (an agent spec's query, e.g. ``""`` for the actor, ``"?policy=plan&plan_horizon=6&plan_value=false"``
for planning) is evaluated on the phases and tasks of a references folder (``compenv references --out
REFS``: the train tasks and the unseen recombinations), on its episodes (the same split, environment
settings, episodes per task and evaluation seed), and each task's mean return is normalized by the
references' random (0) and planner (1) reports of those episodes. The rows have the columns of
``docs/agent/planning-heldout.csv`` (``scripts/planning_heldout.py`` reads them); ``--constant`` adds
each task's best constant action.

    python scripts/score_heldout.py --refs refs/draw12 --run ho-d12-s10 --seed 10 --draw 12 \\
        --policy actor= --policy "plan=?policy=plan&plan_horizon=6&plan_value=false" \\
        --reports evals/d12-s10 --out rows/d12-s10.csv

The reports of the agent are written to ``--reports`` (``POLICY-PHASE.json``), so that a score can be
read again with ``compenv report``; ``--out`` is written atomically. Neither is written over files
that are there already unless ``--force``.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import sys
from pathlib import Path

from compenv.eval.evaluation import evaluate
from compenv.eval.references import PER_TASK
from compenv.eval.report import Report
from compenv.io import atomic_write_text, check_output

FIELDS = ("seed", "draw", "phase", "task", "policy", "score")


def _policy(text: str) -> tuple[str, str]:
    name, sep, query = text.partition("=")
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"--policy {text!r}: expected NAME=QUERY (QUERY may be empty), e.g. actor=")
    if query and not query.startswith("?"):
        raise argparse.ArgumentTypeError(f"--policy {text!r}: the query must start with '?' (or be empty)")
    return name, query


def _references(folder: Path) -> tuple[dict, dict[str, dict[str, Report]]]:
    index_path = folder / "references.json"
    if not index_path.is_file():
        raise ValueError(f"--refs {str(folder)!r} holds no references.json (`compenv references --out DIR` writes it)")
    index = json.loads(index_path.read_text())
    reports = {
        phase: {name: Report.from_json(folder / file) for name, file in files.items()}
        for phase, files in index["files"].items()
    }
    return index, reports


def normalized_scores(report: Report, references: dict[str, Report]) -> dict[str, float]:
    """Each task's normalized score of ``report`` against the phase's references."""
    scaled = report.normalized(references["random"], references["planner"])
    return {task: float(row["score"]) for task, row in scaled.per_task().items()}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--refs", required=True, type=Path, help="a `compenv references` folder of the draw")
    p.add_argument("--run", required=True, help="the WM3C run folder (its final checkpoint is scored)")
    p.add_argument("--seed", required=True, type=int, help="the run's training seed (the rows' seed column)")
    p.add_argument("--draw", required=True, type=int, help="the process draw (the rows' draw column)")
    p.add_argument("--policy", action="append", type=_policy, required=True, metavar="NAME=QUERY")
    p.add_argument("--constant", action="store_true", help="also write each task's best constant action")
    p.add_argument("--reports", type=Path, required=True, help="folder of the agent's reports (a new one)")
    p.add_argument("--out", type=Path, required=True, help="the CSV of rows to write")
    p.add_argument("--force", action="store_true", help="overwrite --out and write into a --reports that holds files")
    args = p.parse_args(argv)
    try:
        names = [name for name, _ in args.policy]
        if len(set(names)) != len(names):
            raise ValueError(f"--policy names {names}: each must be given once")
        check_output(args.out, folder=False, force=args.force)
        check_output(args.reports, force=args.force, option="--reports")
        index, references = _references(args.refs)
        env = index["env_kwargs"] or {}
        if env.get("process_seed") != args.draw:
            raise ValueError(f"--refs are of process_seed={env.get('process_seed')}, not --draw {args.draw}")
    except (OSError, ValueError) as e:  # OutputError is a ValueError
        print(f"score_heldout: {e}", file=sys.stderr)
        return 2
    rows: list[tuple] = []
    args.reports.mkdir(parents=True, exist_ok=True)
    for name, query in args.policy:
        for phase in references:
            ref = references[phase]["random"]
            report = evaluate(
                f"wm3c:{args.run}{query}",
                index["split"],
                phase=phase,
                episodes=len(ref.episodes) // len(ref.tasks),
                seed=ref.seeds[0],
                tasks=ref.tasks,
                progress=False,
                **env,
            )
            report.to_json(args.reports / f"{name}-{phase}.json")
            scores = normalized_scores(report, references[phase])
            rows += [(args.seed, args.draw, phase, t, name, s) for t, s in scores.items()]
    if args.constant:
        for phase in references:
            scores = normalized_scores(references[phase][PER_TASK], references[phase])
            rows += [(args.seed, args.draw, phase, t, "constant", s) for t, s in scores.items()]
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(FIELDS)
    writer.writerows((*r[:5], f"{r[5]:.6f}") for r in rows)
    atomic_write_text(args.out, buf.getvalue())
    print(f"wrote {len(rows)} rows to {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
