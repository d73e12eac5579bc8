"""A report as text: the plain table :meth:`Report.table` prints, and the notes on what its numbers mean."""

from __future__ import annotations

import math
from typing import Any

from compenv.eval.summary import GROUPS

#: A :class:`compenv.eval.report.Report` (not imported: the report imports this module).
Report = Any

#: How each per-task CI was computed (``per_task()[task]["ci_method"]``).
CI_METHODS = {
    "wilson": "Wilson score interval of the success rate (one run)",
    "bootstrap": "percentile bootstrap over episodes (one run)",
    "bootstrap-runs": "stratified percentile bootstrap over runs, then episodes within each run",
}
#: One line per metric, printed under each table: what the numbers are.
METRIC_NOTES = {
    "success": "score: success rate per task (an episode succeeds if success occurs at any step), 95% CIs",
    "return": "scored by return: these tasks report no success (not applicable); score: mean episode return "
    "per task, 95% CIs",
    "normalized": "normalized score per task: (mean return - random's) / (planner's - random's) on the same "
    "tasks (0: random, 1: the planner), 95% CIs over this agent's episodes, the references held fixed",
}


def _interval(ci: tuple[float, float]) -> str:
    """``[lo, hi]``, or ``[-, -]`` where the interval was not computed (NaN: nothing to resample)."""
    lo, hi = ci
    return f"[{lo:.2f}, {hi:.2f}]" if math.isfinite(lo) and math.isfinite(hi) else "[-, -]"


def report_table(report: Report) -> str:
    """Per-task and aggregate results as a plain-text table, with a line on what the numbers are."""
    label = report.metric_label
    lines = [f"{'task':24s} {'kind':14s} {label:>8s} {'95% CI':>16s} {'return':>9s} {'episodes':>8s}"]
    if report.stamp.get("mixed"):
        listed = "; ".join(f"{k}: {v}" for k, v in report.stamp["mixed"].items())
        lines.insert(0, f"note: merged from reports that differ in {listed}")
    for task, row in report.per_task().items():
        lo, hi = row["ci"]
        lines.append(
            f"{task:24s} {row['kind']:14s} {row['score']:8.2f} {f'[{lo:.2f}, {hi:.2f}]':>16s} "
            f"{row['mean_return']:9.1f} {row['episodes']:8d}"
        )
    agg = report.aggregates()
    lines.append("")
    for g in (*GROUPS, "test"):
        if g in agg:
            a = agg[g]
            runs = f", {a['runs']} runs" if a["runs"] > 1 else ""
            lines.append(
                f"{g:14s} mean {a['mean']:.2f} {_interval(a['mean_ci'])}  "
                f"IQM {a['iqm']:.2f} {_interval(a['iqm_ci'])}  ({a['tasks']} tasks{runs})"
            )
    for kind, gap in agg.get("gap", {}).items():
        text = f"compositional gap, {kind} - train: {gap['difference']:.2f} {_interval(gap['difference_ci'])}"
        if report.metric != "return":
            ratio = gap["ratio"]
            text += f"; {kind} / train: " + (
                f"undefined (train {label} 0)" if ratio is None else f"{ratio:.2f} {_interval(gap['ratio_ci'])}"
            )
        lines.append(text)
    lines += ["", *(f"({line})" for line in report_notes(report))]
    return "\n".join(lines)


def report_notes(report: Report) -> list[str]:
    """One line each on what the numbers of :meth:`table` and the markdown report mean."""
    methods = sorted({row["ci_method"] for row in report.per_task().values()})
    runs = report.runs
    return [
        METRIC_NOTES[report.metric],
        "per-task CIs: " + ", ".join(CI_METHODS[m] for m in methods),
        f"{len(runs)} training run(s) x {len(report.seeds)} evaluation seed(s); group CIs: stratified bootstrap "
        + ("over runs, then episodes within run and task" if len(runs) > 1 else "over episodes within task"),
        "IQM: rliable's, the 25% trimmed mean of the runs x tasks scores; gap: a test kind's mean minus (and "
        "over) train's",
        f"privileged: {'yes, the agent read the true state' if report.stamp.get('privileged') else 'no'}",
        *_variation_note(report),
        *_uncomputed_note(report),
    ]


def _uncomputed_note(report: Report) -> list[str]:
    agg = report.aggregates()
    groups = [g for g in (*GROUPS, "test") if g in agg and not math.isfinite(agg[g]["mean_ci"][0])]
    if not groups:
        return []
    return [
        f"group CIs of {', '.join(groups)} not computed ('-'): each of their tasks has one episode of one run, "
        "so no resample can differ from the data; run more episodes"
    ]


def _variation_note(report: Report) -> list[str]:
    variations = (report.stamp.get("env_kwargs") or {}).get("variations")
    if report.split.get("family", "metaworld") != "metaworld" or variations is None:
        return []
    if variations == "metaworld":
        return ["goal variations: Meta-World's 50 pre-sampled ones per task (episode i: variation i % 50)"]
    return ["goal variations: continuous, a fresh one drawn from each episode's seed"]
