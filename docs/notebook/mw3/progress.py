"""A training run's periodic evaluations as markdown rows: the success of each train task (and the
mean over the test tasks, with those at or above 0.2 named) at each evaluation, read from the run
folder's ``evals/stepN-{train,test}.json`` (``wm3c train`` and ``mtsac train`` write them alike).

    python progress.py RUN_FOLDER [RUN_FOLDER ...] [--from STEPS]
"""

import argparse
from pathlib import Path

from compenv.eval.report import Report


def success(path: Path) -> dict[str, float]:
    """Each task's success rate in the report file at ``path``, in the report's task order."""
    return {task: cell["score"] for task, cell in Report.from_json(path).per_task().items()}


def rows(run: Path, start: int) -> list[str]:
    out = []
    for train in sorted(run.glob("evals/step*-train.json")):
        step = int(train.name[4:13])
        if step < start:
            continue
        tasks = success(train)
        cells = [f"{step // 1000}k", " / ".join(f"{tasks[t]:.1f}" for t in tasks)]
        test = train.with_name(train.name.replace("-train", "-test"))
        if test.exists():
            t = success(test)
            solved = ", ".join(f"{k} {v:.1f}" for k, v in t.items() if v >= 0.2)
            cells.append(f"{sum(t.values()) / len(t):.2f}" + (f" ({solved})" if solved else ""))
        out.append("| " + " | ".join(cells) + " |")
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--from", dest="start", type=int, default=0, help="the first env step shown")
    args = parser.parse_args()
    for run in args.runs:
        first = next(iter(sorted(run.glob("evals/step*-train.json"))), None)
        order = " / ".join(success(first)) if first else "no evaluations yet"
        print(f"{run}: env steps | {order} | test tasks: mean (those >= 0.2)")
        print("\n".join(rows(run, args.start)))


if __name__ == "__main__":
    main()
