"""Two agents side by side on the same episodes: paired differences, probability of improvement, profiles.

rliable's tools (Agarwal et al., 2021) for comparing agents: the probability of improvement
``P(X > Y)`` (the mean over tasks of the Mann-Whitney statistic of X's scores against Y's), and
performance profiles (the fraction of runs x tasks scores above each threshold). Both reports must
be of one split and environment settings and score the same metric; the units compared are
training runs when either agent has several, else the episodes both met (paired by task, seed and
episode index). All CIs are 95% stratified percentile bootstraps (strata: tasks).
"""

from __future__ import annotations

import os
import zlib
from pathlib import Path
from typing import Any

import numpy as np

from compenv.eval.compat import check_compatible
from compenv.eval.report import Report, ReportError
from compenv.eval.stats import N_BOOTSTRAP, percentile_ci, stratified_bootstrap


def _check(x: Report, y: Report) -> list[str]:
    check_compatible(x, y, "compare")
    tasks = [t for t in x.tasks if t in set(y.tasks)]
    if not tasks:
        raise ReportError("the two reports share no task")
    return tasks


def _episode_scores(report: Report) -> dict[str, dict[tuple[int, int], float]]:
    """``{task: {(seed, episode): score}}``, averaged over the runs that met the episode."""
    out: dict[str, dict[tuple[int, int], list[float]]] = {}
    for e in report.episodes:
        value = report.episode_score(e)
        out.setdefault(e.task, {}).setdefault((e.seed, e.episode), []).append(value)
    return {t: {k: float(np.mean(v)) for k, v in eps.items()} for t, eps in out.items()}


def _units(x: Report, y: Report, tasks: list[str]) -> tuple[str, dict[str, tuple[np.ndarray, np.ndarray]]]:
    """The scores compared on each task: per-run scores, or the paired episodes' scores."""
    if len(x.runs) > 1 or len(y.runs) > 1:
        mx, my = x.score_matrix(tasks), y.score_matrix(tasks)
        return "runs", {t: (mx[t], my[t]) for t in tasks}
    ex, ey = _episode_scores(x), _episode_scores(y)
    out = {}
    for t in tasks:
        keys = sorted(set(ex[t]) & set(ey[t]))
        if not keys:
            raise ReportError(f"task {t!r}: the two reports share no episode (evaluate both with the same seed)")
        out[t] = (np.array([ex[t][k] for k in keys]), np.array([ey[t][k] for k in keys]))
    return "paired episodes", out


def _settings(name: str) -> tuple[str, list[str]] | None:
    """``"agent(a=1, b=f(c, d))"`` as ``("agent", ["a=1", "b=f(c, d)"])``; None if ``name`` is not of that form."""
    head, sep, rest = name.partition("(")
    if not sep or not head or not rest.endswith(")"):
        return None
    items, depth, current = [], 0, ""
    for ch in rest[:-1]:
        if ch == "," and depth == 0:
            items.append(current.strip())
            current = ""
            continue
        depth += (ch == "(") - (ch == ")")
        current += ch
    if current.strip():
        items.append(current.strip())
    return head, items


def short_names(x: str, y: str) -> tuple[str, str]:
    """Two agents' names without the settings they share (``...`` in their place) when both are of the
    form ``name(settings)``, e.g. ``wm3c(..., policy=plan(horizon=6))`` and ``wm3c(...)``; else as given."""
    px, py = _settings(x), _settings(y)
    if px is None or py is None or x == y:
        return x, y
    shared = set(px[1]) & set(py[1])
    if not shared:
        return x, y

    def short(head: str, items: list[str]) -> str:
        own = [i for i in items if i not in shared]
        return f"{head}(" + ", ".join(["...", *own]) + ")"

    return short(*px), short(*py)


def _mann_whitney(a: np.ndarray, b: np.ndarray) -> float:
    """``P(a > b) + P(a = b) / 2`` over all pairs of one score of ``a`` and one of ``b``."""
    diff = a[:, None] - b[None, :]
    return float(np.mean((diff > 0) + 0.5 * (diff == 0)))


def compare(x: Report, y: Report, taus: np.ndarray | None = None) -> dict[str, Any]:
    """X against Y: per task the paired difference of scores and ``P(X > Y)``, overall ``P(X > Y)``
    (rliable's probability of improvement) and both agents' performance profiles, each with a 95% CI.

    ``taus``: the thresholds of the profiles (default: 21 from the lowest to the highest score seen).
    """
    tasks = _check(x, y)
    unit, units = _units(x, y, tasks)
    paired = unit == "paired episodes"
    per_task: dict[str, dict[str, Any]] = {}
    poi_boot = np.zeros(N_BOOTSTRAP)
    for task in tasks:
        a, b = units[task]
        rng = np.random.default_rng([2, zlib.crc32(task.encode())])
        if paired:  # resample the pairs together
            idx = rng.integers(0, a.size, size=(N_BOOTSTRAP, a.size))
            ia, ib = idx, idx
        else:
            ia = rng.integers(0, a.size, size=(N_BOOTSTRAP, a.size))
            ib = rng.integers(0, b.size, size=(N_BOOTSTRAP, b.size))
        diff_boot = a[ia].mean(axis=1) - b[ib].mean(axis=1)
        if paired:  # paired episodes: the probability that X does better on the same episode
            d = a[ia] - b[ib]
            task_poi_boot = np.mean((d > 0) + 0.5 * (d == 0), axis=1)
            poi = float(np.mean((a > b) + 0.5 * (a == b)))
        else:
            task_poi_boot = np.array([_mann_whitney(a[ia[k]], b[ib[k]]) for k in range(N_BOOTSTRAP)])
            poi = _mann_whitney(a, b)
        poi_boot += task_poi_boot / len(tasks)
        per_task[task] = {
            "kind": x.kind(task),
            "x": float(a.mean()),
            "y": float(b.mean()),
            "difference": float(a.mean() - b.mean()),
            "difference_ci": percentile_ci(diff_boot),
            "probability_of_improvement": poi,
            "units": int(a.size) if paired else (int(a.size), int(b.size)),
        }
    scores_x = np.concatenate([x.score_matrix(tasks)[t] for t in tasks])
    scores_y = np.concatenate([y.score_matrix(tasks)[t] for t in tasks])
    if taus is None:
        lo, hi = min(scores_x.min(), scores_y.min()), max(scores_x.max(), scores_y.max())
        taus = np.linspace(lo, hi if hi > lo else lo + 1.0, 21)
    names = x.stamp.get("agent_name", x.stamp.get("agent")), y.stamp.get("agent_name", y.stamp.get("agent"))
    return {
        "x": names[0],
        "y": names[1],
        "labels": list(short_names(*map(str, names))),
        "metric": x.metric,
        "units": unit,
        "tasks": tasks,
        "probability_of_improvement": float(np.mean([per_task[t]["probability_of_improvement"] for t in tasks])),
        "probability_of_improvement_ci": percentile_ci(poi_boot),
        "per_task": per_task,
        "profiles": {
            "taus": [float(t) for t in taus],
            "x": performance_profile(x, taus, tasks),
            "y": performance_profile(y, taus, tasks),
        },
    }


def performance_profile(report: Report, taus: np.ndarray, tasks: list[str] | None = None) -> dict[str, Any]:
    """rliable's score distribution: the fraction of the runs x tasks scores above each ``tau``, with CIs
    from a stratified bootstrap (each task's runs resampled, then each run's episodes)."""
    tasks = tasks or report.tasks
    taus = np.asarray(taus, dtype=float)
    matrix = report.score_matrix(tasks)
    # each task weighs the same, whatever its number of runs (rliable's tasks x runs average)
    cells = {t: v for t, v in stratified_bootstrap(report.cells(), salt=3).items() if t in tasks}
    boot = np.mean([np.mean(cells[t][:, :, None] > taus, axis=1) for t in tasks], axis=0)  # (N_BOOTSTRAP, taus)
    values = np.mean([np.mean(matrix[t][:, None] > taus, axis=0) for t in tasks], axis=0)
    lo, hi = np.percentile(boot, [2.5, 97.5], axis=0)
    return {"fraction_above": values.tolist(), "ci_low": lo.tolist(), "ci_high": hi.tolist()}


def comparison_markdown(result: dict[str, Any]) -> str:
    """The comparison as markdown: probability of improvement, per-task paired differences, profiles."""
    lo, hi = result["probability_of_improvement_ci"]
    labels = result["labels"]
    lines = [
        f"# {labels[0]} (X) vs {labels[1]} (Y)",
        "",
        f"- scored by: {result['metric']}; compared units: {result['units']}; {len(result['tasks'])} tasks",
        f"- probability of improvement P(X > Y): **{result['probability_of_improvement']:.3f}** [{lo:.3f}, {hi:.3f}]"
        " (rliable's: the mean over tasks of P(a unit of X scores above a unit of Y), ties counting half)",
        "- difference: X's task score minus Y's, 95% bootstrap CI"
        + (" over the paired episodes" if result["units"] == "paired episodes" else " over runs"),
        "",
        "| task | kind | X | Y | X - Y | 95% CI | P(X > Y) |",
        "|---|---|---|---|---|---|---|",
    ]
    for task, row in result["per_task"].items():
        dlo, dhi = row["difference_ci"]
        lines.append(
            f"| {task} | {row['kind']} | {row['x']:.3f} | {row['y']:.3f} | {row['difference']:.3f} | "
            f"[{dlo:.3f}, {dhi:.3f}] | {row['probability_of_improvement']:.2f} |"
        )
    prof = result["profiles"]
    lines += [
        "",
        "## Performance profiles (fraction of runs x tasks scoring above tau)",
        "",
        "| tau | X | Y |",
        "|---|---|---|",
    ]
    for i, tau in enumerate(prof["taus"]):
        lines.append(f"| {tau:.3f} | {prof['x']['fraction_above'][i]:.3f} | {prof['y']['fraction_above'][i]:.3f} |")
    if labels != [result["x"], result["y"]]:  # the settings left out of the title
        lines += ["", "## The two agents in full", "", f"- X: `{result['x']}`", f"- Y: `{result['y']}`"]
    return "\n".join(lines) + "\n"


def profile_plot(result: dict[str, Any], path: str | os.PathLike) -> Path:
    """Both agents' performance profiles with their 95% CI bands (PNG)."""
    from compenv.io import pyplot, write_png

    plt = pyplot()
    prof = result["profiles"]
    fig, ax = plt.subplots(figsize=(5, 3.4))
    for key, label, colour in zip("xy", result["labels"], ("tab:blue", "tab:orange"), strict=True):
        p = prof[key]
        ax.plot(prof["taus"], p["fraction_above"], color=colour, label=f"{key.upper()}: {label}"[:60])
        ax.fill_between(prof["taus"], p["ci_low"], p["ci_high"], color=colour, alpha=0.2)
    ax.set_xlabel(f"{result['metric']} threshold tau")
    ax.set_ylabel("fraction of runs x tasks > tau")
    ax.set_ylim(0, 1.02)
    ax.legend(fontsize=6)
    ax.set_title(f"P(X > Y) = {result['probability_of_improvement']:.2f}", fontsize=9)
    return write_png(fig, path, dpi=110, bbox_inches="tight")
