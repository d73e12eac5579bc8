"""A report's summary numbers: per task, per token, per group (mean, IQM, gap) and CI half-widths.

Each is a function of a :class:`~compenv.eval.report.Report`'s episode scores (``report.cells()``)
and its split; :class:`Report` computes each once and keeps it (``Report.per_task()`` and the
others), so writing a report's files does not rerun the bootstrap. Conventions are rliable's
(:mod:`compenv.eval.stats`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from compenv.eval.stats import interquartile_mean, percentile_ci, stratified_bootstrap, wilson_interval

#: A :class:`compenv.eval.report.Report` (not imported: the report imports this module).
Report = Any

GROUPS = ("train", "recombination", "novel")
#: The test kinds the compositional gap is given for ("test": recombination and novel together).
GAP_KINDS = ("recombination", "novel", "test")


def per_task(report: Report) -> dict[str, dict[str, Any]]:
    """For each task: kind, ``score`` with its 95% CI ``ci`` (Wilson's for a success rate of one run,
    else the stratified bootstrap), success rate, mean return, episodes and mean steps to success."""
    cells = report.cells()
    wilson = {t for t, runs in cells.items() if len(runs) == 1 and report.metric == "success"}
    # each task has its own generator: bootstrapping only the tasks that need it leaves the others' numbers
    boot = stratified_bootstrap({t: runs for t, runs in cells.items() if t not in wilson}, salt=0)
    with_success = report.raw_metric == "success"
    by_task: dict[str, list[Any]] = {}
    for e in report.episodes:
        by_task.setdefault(e.task, []).append(e)
    out = {}
    for task in report.tasks:
        eps = by_task[task]
        steps = [e.first_success_step for e in eps if e.first_success_step is not None]
        runs = list(cells[task].values())
        if task in wilson:
            ci, method = wilson_interval(int(runs[0].sum()), runs[0].size), "wilson"
        elif len(runs) == 1 and runs[0].size == 1:  # one value: every resample is that value, no interval
            ci, method = (math.nan, math.nan), "bootstrap"
        else:
            ci, method = percentile_ci(boot[task].mean(axis=1)), "bootstrap-runs" if len(runs) > 1 else "bootstrap"
        out[task] = {
            "kind": report.kind(task),
            "score": float(np.mean([v.mean() for v in runs])),
            "ci": ci,
            "ci_method": method,
            "runs": len(runs),
            "success": float(np.mean([bool(e.success) for e in eps])) if with_success else None,
            "mean_return": float(np.mean([e.episode_return for e in eps])),
            "episodes": len(eps),
            "mean_steps_to_success": float(np.mean(steps)) if steps else None,
        }
    return out


def per_token(report: Report, tasks: dict[str, dict[str, Any]]) -> dict[str, dict[str, dict[str, Any]]]:
    """For each component and token: the mean score of the train tasks and of the test tasks with it
    (``tasks``: :func:`per_task`'s rows). The keys name the metric (``train_success``, ``test_return``,
    ``train_score``, ...)."""
    label = report.metric_label
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for task, tokens in report.split["tokens"].items():
        if task not in tasks:
            continue
        side = "train" if tasks[task]["kind"] == "train" else "test"
        for comp, tok in tokens.items():
            cell = out.setdefault(comp, {}).setdefault(tok, {"train": [], "test": []})
            cell[side].append(tasks[task]["score"])
    return {
        comp: {
            tok: {
                f"train_{label}": float(np.mean(c["train"])) if c["train"] else None,
                f"test_{label}": float(np.mean(c["test"])) if c["test"] else None,
                "train_tasks": len(c["train"]),
                "test_tasks": len(c["test"]),
            }
            for tok, c in sorted(toks.items())
        }
        for comp, toks in out.items()
    }


def groups(report: Report) -> dict[str, list[str]]:
    """The tasks of each group: ``train``, ``recombination``, ``novel`` and ``test`` (both test kinds)."""
    out = {g: [t for t in report.tasks if report.kind(t) == g] for g in GROUPS}
    out["test"] = out["recombination"] + out["novel"]
    return {g: tasks for g, tasks in out.items() if tasks}


def _group_ci(samples: np.ndarray, tasks: list[str], cells: dict[str, dict[str, np.ndarray]]) -> tuple[float, float]:
    """A group statistic's bootstrap CI, or NaNs where the resamples cannot vary: every task of the group
    has a single episode in a single run (resampling one value gives that value, a point, not an interval)."""
    if all(len(cells[t]) == 1 and next(iter(cells[t].values())).size == 1 for t in tasks):
        return (math.nan, math.nan)
    return percentile_ci(samples)


def aggregates(report: Report) -> dict[str, Any]:
    """Mean and IQM score over the tasks of each group, with CIs, and the compositional gap per kind.

    ``mean``: the mean over the group's tasks of each task's score; ``iqm``: rliable's IQM of the
    group's runs x tasks matrix; both CIs from one stratified bootstrap (not computed, NaN, where
    every task of the group has one episode of one run: there is nothing to resample).
    ``gap[kind]`` for each test kind (and ``test``, both): ``difference`` (kind's mean - train's)
    and ``ratio`` (kind's mean / train's; not given for returns, whose sign is arbitrary), each
    with its CI; resamples whose train mean is <= 0 have no ratio (``ratio_undefined_fraction``).
    """
    cells = report.cells()
    boot = stratified_bootstrap(cells, salt=1)
    matrix = report.score_matrix()
    out: dict[str, Any] = {}
    means_boot: dict[str, np.ndarray] = {}
    grouped = groups(report)
    for g, tasks in grouped.items():
        means_boot[g] = np.mean([boot[t].mean(axis=1) for t in tasks], axis=0)
        iqm_boot = interquartile_mean(np.concatenate([boot[t] for t in tasks], axis=1), axis=1)
        out[g] = {
            "tasks": len(tasks),
            "runs": max(matrix[t].size for t in tasks),
            "mean": float(np.mean([matrix[t].mean() for t in tasks])),
            "mean_ci": _group_ci(means_boot[g], tasks, cells),
            "iqm": interquartile_mean(np.concatenate([matrix[t] for t in tasks])),
            "iqm_ci": _group_ci(iqm_boot, tasks, cells),
        }
    if "train" in out:
        gap = {}
        train_mean, train_boot = out["train"]["mean"], means_boot["train"]
        for kind in GAP_KINDS:
            if kind not in out:
                continue
            both = grouped["train"] + grouped[kind]
            row: dict[str, Any] = {
                "difference": out[kind]["mean"] - train_mean,
                "difference_ci": _group_ci(means_boot[kind] - train_boot, both, cells),
                "ratio": None,
                "ratio_ci": (math.nan, math.nan),
                "ratio_undefined_fraction": 1.0,
            }
            if report.metric != "return":
                with np.errstate(divide="ignore", invalid="ignore"):
                    ratio_boot = np.where(train_boot > 0, means_boot[kind] / train_boot, np.nan)
                row["ratio"] = out[kind]["mean"] / train_mean if train_mean > 0 else None
                row["ratio_ci"] = _group_ci(ratio_boot, both, cells)
                row["ratio_undefined_fraction"] = float(np.mean(~np.isfinite(ratio_boot)))
            gap[kind] = row
        if gap:
            out["gap"] = gap
    return out


def halfwidths(
    tasks: dict[str, dict[str, Any]], agg: dict[str, Any], grouped: dict[str, list[str]], target: float | None = None
) -> dict[str, dict[str, Any]]:
    """Each task's and group's CI half-width and, with ``target``, about how many episodes per task
    (one run) or runs (several) would bring it to ``target`` (a half-width shrinks as 1/sqrt(n)).

    ``tasks``, ``agg`` and ``grouped``: :func:`per_task`, :func:`aggregates` and :func:`groups`.
    """
    if target is not None and not (isinstance(target, (int, float)) and math.isfinite(target) and target > 0):
        raise ValueError(f"the target half-width must be a positive number, got {target!r}")
    out: dict[str, dict[str, Any]] = {}
    rows = [(t, r["ci"], r["runs"], r["episodes"] // max(r["runs"], 1)) for t, r in tasks.items()]
    for g, names in grouped.items():
        runs = agg[g]["runs"]
        rows.append((f"group:{g}", agg[g]["mean_ci"], runs, min(tasks[t]["episodes"] for t in names) // runs))
    for name, (lo, hi), runs, episodes in rows:
        half = (hi - lo) / 2 if math.isfinite(lo) and math.isfinite(hi) else math.nan
        row: dict[str, Any] = {"halfwidth": half, "runs": runs, "episodes_per_run": episodes}
        if target is not None and math.isfinite(half):
            factor = (half / target) ** 2 if half > 0 else 0.0
            unit = "runs" if runs > 1 else "episodes_per_run"
            have = runs if runs > 1 else episodes
            row["needed"] = {unit: max(have, math.ceil(have * factor))}
        out[name] = row
    return out
