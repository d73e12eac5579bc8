"""A split's reference agents on the protocol's episodes: the lines an agent's scores are read against.

On CompSynth: random (0 of the normalized score), the planner (1), each constant action, the
best single constant action and each task's best constant action
(:func:`compenv.reference.best_constant_actions`). On a process whose actions act through the
task (``action_binding`` > 0) an agent above the best single constant action reads the task and
one above each task's best constant action also reads the state. On CompMW: random and the
scripted expert. ``compenv references`` writes them (:func:`write_references`), :func:`reference_lines`
reads them back as the lines ``wm3c plot --references`` draws.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from compenv.eval.compat import check_compatible
from compenv.eval.report import Report, ReportError
from compenv.io import atomic_write_text
from compenv.tasks.splits import Split, load_split

__all__ = ["REFERENCE_AGENTS", "evaluate_references", "reference_lines", "reference_scores", "write_references"]

#: the reference agents evaluated for each family, by name (``compenv eval --agent`` specs)
REFERENCE_AGENTS: dict[str, tuple[str, ...]] = {
    "synthetic": ("random", "constant:0", "constant:1", "constant:2", "planner"),
    "metaworld": ("random", "expert"),
}
#: the names of the two constant-action references derived from the three constant actions' reports
SINGLE, PER_TASK = "constant:single", "constant:per-task"
#: the test tasks' kinds whose mean is reported beside the train tasks'
TEST_KINDS = ("recombination", "novel")


def evaluate_references(
    split: str | os.PathLike | Split = "synthetic",
    episodes: int = 5,
    seed: int = 0,
    *,
    phases: Sequence[str] = ("train", "test"),
    tasks: Sequence[str] | None = None,
    progress: bool = True,
    **env_kwargs: Any,
) -> dict[str, dict[str, Report]]:
    """``{phase: {name: report}}`` of every reference agent of ``split``'s family, on the same episodes.

    CompSynth adds :data:`SINGLE` (the constant action best over the phase's tasks) and
    :data:`PER_TASK` (each task's best), both chosen on these episodes: upper bounds of a
    state-blind policy, not agents. ``tasks`` restricts each phase to those of its tasks.
    """
    from compenv.eval.evaluation import evaluate
    from compenv.reference import best_constant_actions

    sp = split if isinstance(split, Split) else load_split(split)
    if sp.family not in REFERENCE_AGENTS:
        raise ValueError(f"no reference agents for family {sp.family!r}; known: {sorted(REFERENCE_AGENTS)}")
    bad = [p for p in phases if p not in ("train", "test")]
    if bad:
        raise ValueError(f"phases {bad} are not train or test (each phase's references are their own lines)")
    unknown = sorted(set(tasks or ()) - set(sp.train) - set(sp.test))
    if unknown:
        raise ValueError(f"tasks {unknown} are not tasks of split {sp.name!r}")
    out: dict[str, dict[str, Report]] = {}
    for phase in phases:
        names = sp.train if phase == "train" else sp.test
        chosen = [t for t in names if tasks is None or t in tasks]
        if not chosen:
            continue
        reports = {
            name: evaluate(
                name, sp, phase=phase, episodes=episodes, seed=seed, tasks=chosen, progress=progress, **env_kwargs
            )
            for name in REFERENCE_AGENTS[sp.family]
        }
        constants = {int(n.partition(":")[2]): r for n, r in reports.items() if n.startswith("constant:")}
        if constants:
            best = best_constant_actions(constants)
            reports[SINGLE] = Report(
                dict(constants[best["single"]].split),
                list(constants[best["single"]].episodes),
                {**constants[best["single"]].stamp, "agent": SINGLE, "action": best["single"]},
            )
            reports[PER_TASK] = best["report"]
        out[phase] = reports
    return out


def _group_means(report: Report) -> dict[str, float]:
    """The mean over tasks of each group (train, recombination, novel) present in ``report``."""
    summary = report.aggregates()
    return {kind: float(summary[kind]["mean"]) for kind in ("train", *TEST_KINDS) if kind in summary}


def reference_scores(references: dict[str, dict[str, Report]]) -> dict[str, dict[str, dict[str, Any]]]:
    """``{phase: {name: {"score": {group: mean}, "normalized": {group: mean} | None}}}``.

    ``score`` is the raw metric (success rate on CompMW, mean return on CompSynth), ``normalized``
    the score between random (0) and the planner (1) where both are there (CompSynth).
    """
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for phase, reports in references.items():
        low, high = reports.get("random"), reports.get("planner")
        scale = low is not None and high is not None
        out[phase] = {
            name: {
                "score": _group_means(report),
                "normalized": _group_means(report.normalized(low, high)) if scale else None,
            }
            for name, report in reports.items()
        }
    return out


def _file_name(name: str, phase: str) -> str:
    return f"{name.replace(':', '-')}-{phase}.json"


def write_references(references: dict[str, dict[str, Report]], out: str | os.PathLike) -> list[Path]:
    """Each reference's report as ``NAME-PHASE.json`` in ``out``, and ``references.json`` / ``.md``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    scores = reference_scores(references)
    files = {phase: {name: _file_name(name, phase) for name in reports} for phase, reports in references.items()}
    stamp = next(iter(next(iter(references.values())).values())).stamp
    index = {
        "split": stamp.get("split"),
        "env_kwargs": stamp.get("env_kwargs"),
        "files": files,
        "scores": scores,
        "per_task_action": {
            phase: reports[PER_TASK].stamp["per_task_action"]
            for phase, reports in references.items()
            if PER_TASK in reports
        },
    }
    written = [atomic_write_text(out / "references.json", json.dumps(index, indent=1, default=_jsonable))]
    for phase, reports in references.items():
        for name, report in reports.items():
            written.append(report.to_json(out / files[phase][name]))
    written.append(atomic_write_text(out / "references.md", references_markdown(scores)))
    return written


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"not JSON: {type(value).__name__}")


def _number(value: float) -> str:
    """Three decimals, without the sign of a rounded zero."""
    return f"{value:.3f}".replace("-0.000", "0.000")


def references_markdown(scores: dict[str, dict[str, dict[str, Any]]]) -> str:
    """A table per phase: each reference's mean score per group (and normalized score on CompSynth)."""
    lines = ["# Reference agents", ""]
    for phase, rows in scores.items():
        groups = sorted({g for row in rows.values() for g in row["score"]}, key=("train", *TEST_KINDS).index)
        normalized = any(row["normalized"] is not None for row in rows.values())
        head = [f"{g} score" for g in groups] + ([f"{g} normalized" for g in groups] if normalized else [])
        lines += [f"## {phase} tasks", "", "| reference | " + " | ".join(head) + " |", "|---" * (len(head) + 1) + "|"]
        for name, row in rows.items():
            cells = [_number(row["score"][g]) for g in groups]
            if normalized:
                cells += [_number(row["normalized"][g]) if row["normalized"] else "-" for g in groups]
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        lines.append("")
    lines.append(
        f"`{SINGLE}` is the constant action best over the phase's tasks, `{PER_TASK}` each task's best; both are "
        "chosen on these episodes (upper bounds of a policy that does not read the state, not agents)."
    )
    return "\n".join(lines) + "\n"


def reference_lines(
    folder: str | os.PathLike,
    runs: Mapping[str, Report | dict[str, Any]] | None = None,
    names: Sequence[str] | None = None,
) -> dict[str, dict[str, float]]:
    """``{key: {name: value}}`` for keys ``train``, ``test`` and ``task/NAME`` of a :func:`write_references` folder.

    Each value is the reference's mean over the phase's tasks of its per-task mean score (``task/NAME``:
    that task's). ``runs`` (``{phase: report or its dict}``, e.g. a training run's evaluation
    reports) must have met the same episodes: the same split, environment settings and evaluation
    seeds, or a clear error says what differs. ``names`` keeps only those references.
    """
    folder = Path(folder)
    index_path = folder / "references.json"
    if not index_path.is_file():
        raise ValueError(f"{str(folder)!r} holds no references.json: write it with `compenv references --out DIR`")
    index = json.loads(index_path.read_text())
    out: dict[str, dict[str, float]] = {}
    for phase, files in index["files"].items():
        for name, file in files.items():
            if names is not None and name not in names:
                continue
            ref = Report.from_json(folder / file)
            run = (runs or {}).get(phase)
            if run is not None:
                run = run if isinstance(run, Report) else Report.from_dict(run, source=f"the {phase} evaluation")
                try:
                    check_compatible(run, ref, "normalize", role=name)
                except ReportError as err:
                    raise ValueError(f"{folder / file}: {err}") from None
                if ref.seeds != run.seeds:
                    raise ValueError(
                        f"{folder / file}: the {name} reference ran on evaluation seeds {ref.seeds}, the "
                        f"{phase} evaluation on {run.seeds}: rerun `compenv references --seed {run.seeds[0]}`"
                    )
            per_task = {t: float(v.mean()) for t, v in ref.score_matrix().items()}
            out.setdefault(phase, {})[name] = float(np.mean(list(per_task.values())))
            for task, value in per_task.items():
                out.setdefault("task/" + task, {})[name] = value
    return out
