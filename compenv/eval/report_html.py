"""A report as one self-contained HTML file (``compenv report --html``): the verb x object heatmap,
per-task and per-token bars with their 95% intervals, adaptation and learning curves where given,
the aggregates, the stamp, and links to the episodes' videos the report lists.

Every figure is inline SVG drawn here (:mod:`compenv.eval.html`), every number the same as the
markdown report's (the report's own summaries); hovering a mark shows its details. The page loads
nothing from the network.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from compenv.eval import html as H
from compenv.eval.report import GROUPS, METRIC_AXIS_LABELS, Report
from compenv.tasks.catalog import get_family

__all__ = ["learning_curve_points", "report_html", "write_report_html"]


def _fmt(x: Any) -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.3f}"


def _ci(ci: Sequence[Any]) -> str:
    return f"[{_fmt(ci[0])}, {_fmt(ci[1])}]"


def _scale(report: Report) -> tuple[float, float]:
    if report.metric == "success":
        return 0.0, 1.0
    values = [row["score"] for row in report.per_task().values()]
    return min(values), max(values)


def heatmap_svg(report: Report) -> str:
    """The verb x object grid: each evaluated cell coloured by score and marked T, R or N; gray: not evaluated."""
    family = get_family(report.split.get("family", "metaworld"))
    comps = list(family.components)
    if len(comps) != 2:
        return f'<p class="note">no heatmap: family {H.esc(family.name)} has {len(comps)} language components</p>'
    rows_c, cols_c = comps
    per_task = report.per_task()
    cells: dict[tuple[str, str], list[tuple[str, dict[str, Any]]]] = {}
    for task, row in per_task.items():
        tokens = report.split["tokens"][task]
        cells.setdefault((tokens[rows_c], tokens[cols_c]), []).append((task, row))
    rows = [t for t in family.components[rows_c] if any(k[0] == t for k in cells)]
    cols = [t for t in family.components[cols_c] if any(k[1] == t for k in cells)]
    low, high = _scale(report)
    size, left, top = 46, 110, 110
    width, height = left + size * len(cols) + 90, top + size * len(rows) + 40
    marks = {"train": "T", "recombination": "R", "novel": "N"}
    out = [f'<svg id="heatmap-svg" xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" role="img">']
    for j, col in enumerate(cols):
        x = left + j * size + size / 2
        out.append(
            f'<text x="{x:.0f}" y="{top - 6}" font-size="11" transform="rotate(-55 {x:.0f} {top - 6})">'
            f"{H.esc(col)}</text>"
        )
    for i, row_token in enumerate(rows):
        y = top + i * size + size / 2 + 4
        out.append(f'<text x="{left - 6}" y="{y:.0f}" font-size="11" text-anchor="end">{H.esc(row_token)}</text>')
        for j, col in enumerate(cols):
            x, y0 = left + j * size, top + i * size
            entries = cells.get((row_token, col))
            if entries is None:
                out.append(f'<rect x="{x}" y="{y0}" width="{size}" height="{size}" fill="#f4f4f4" stroke="#fff"/>')
                continue
            value = sum(r["score"] for _, r in entries) / len(entries)
            kinds = sorted({r["kind"] for _, r in entries}, key=GROUPS.index)
            detail = "\n".join(
                f"{task} ({r['kind']}): {report.metric_label} {_fmt(r['score'])} {_ci(r['ci'])}, "
                f"{r['episodes']} episodes"
                for task, r in entries
            )
            edge = H.KIND_HEX[kinds[-1]] if kinds[-1] != "train" else "#ffffff"
            out.append(
                H._mark(
                    f'<rect class="heat" x="{x}" y="{y0}" width="{size}" height="{size}" '
                    f'fill="{H.colour(value, low, high)}" '
                    f'stroke="{edge}" stroke-width="{3 if kinds[-1] != "train" else 1}"',
                    detail,
                )
            )
            ink = "#000" if H.light(value, low, high) else "#fff"
            label = "".join(marks[k] for k in kinds)
            out.append(
                f'<text x="{x + size / 2}" y="{y0 + size / 2 - 2}" font-size="10" text-anchor="middle" fill="{ink}" '
                f'pointer-events="none">{label}</text><text x="{x + size / 2}" y="{y0 + size / 2 + 11}" font-size="10" '
                f'text-anchor="middle" fill="{ink}" pointer-events="none">{value:.2f}</text>'
            )
    out.append(
        f'<text x="{left}" y="{height - 14}" font-size="11">rows: {H.esc(rows_c)}; columns: {H.esc(cols_c)}; '
        "T train, R recombination (blue edge), N novel (red edge); gray: not evaluated</text>"
    )
    out.append("</svg>")
    return "".join(out)


def task_bars_svg(report: Report) -> str:
    """Each task's score with its 95% interval, coloured by kind."""
    per_task = report.per_task()
    order = sorted(per_task, key=lambda t: (GROUPS.index(per_task[t]["kind"]), t))
    low, high = _scale(report)
    groups = []
    for task in order:
        row = per_task[task]
        detail = (
            f"{task} ({row['kind']})\n"
            f"{report.metric_label} {_fmt(row['score'])} {_ci(row['ci'])} ({row['ci_method']})\n"
            f"{row['episodes']} episodes, {row['runs']} run(s); mean return {row['mean_return']:.1f}"
        )
        bar = {"value": row["score"], "ci": row["ci"], "colour": H.KIND_HEX[row["kind"]], "detail": detail}
        groups.append((task, [bar]))
    present = [k for k in GROUPS if any(per_task[t]["kind"] == k for t in order)]
    return H.bars_svg(groups, f"{METRIC_AXIS_LABELS[report.metric]} (95% CI)", low, high,
                      legend=[(k, H.KIND_HEX[k]) for k in present])  # fmt: skip


def token_intervals(report: Report) -> dict[tuple[str, str, str], tuple[float, float]]:
    """The 95% CI of each token's train and test score, ``{(component, token, side): (lo, hi)}``.

    The mean over the tasks with the token of each task's resampled score, from the protocol's
    stratified bootstrap (:func:`compenv.eval.stats.stratified_bootstrap`, the aggregates' salt);
    NaNs where every such task has one episode of one run (nothing to resample).
    """
    import numpy as np

    from compenv.eval.stats import percentile_ci, stratified_bootstrap

    cells = report.cells()
    boot = stratified_bootstrap(cells, salt=1)
    members: dict[tuple[str, str, str], list[str]] = {}
    for task in report.tasks:
        side = "train" if report.kind(task) == "train" else "test"
        for comp, tok in report.split["tokens"][task].items():
            members.setdefault((comp, tok, side), []).append(task)
    out = {}
    for key, tasks in members.items():
        if all(len(cells[t]) == 1 and next(iter(cells[t].values())).size == 1 for t in tasks):
            out[key] = (math.nan, math.nan)
        else:
            out[key] = percentile_ci(np.mean([boot[t].mean(axis=1) for t in tasks], axis=0))
    return out


def token_bars_svg(report: Report) -> str:
    """Per component, each token's score on the train tasks and on the test tasks that hold it, with 95% CIs."""
    label = report.metric_label
    low, high = _scale(report)
    kinds = {report.kind(t) for t in report.tasks}
    sides = [s for s, present in (("train", "train" in kinds), ("test", bool(kinds - {"train"}))) if present]
    colours = {"train": H.KIND_HEX["train"], "test": H.KIND_HEX["recombination"]}
    intervals = token_intervals(report)
    out = []
    for comp, toks in report.per_token().items():
        groups = []
        for tok, c in toks.items():
            bars = []
            for side in sides:
                value = c[f"{side}_{label}"]
                ci = intervals.get((comp, tok, side))
                shown = f" {_ci(ci)}" if ci is not None else ""
                detail = f"{comp} {tok}: {side} {label} {_fmt(value)}{shown} over {c[f'{side}_tasks']} task(s)"
                bars.append({"value": value, "ci": ci, "colour": colours[side], "detail": detail})
            groups.append((tok, bars))
        out.append(f"<h3>{H.esc(comp)}</h3>")
        out.append(H.bars_svg(groups, f"{label} ({comp}, 95% CI)", low, high, legend=[(s, colours[s]) for s in sides]))
    return "".join(out)


def adaptation_svg(adaptation: Any) -> str:
    """The adaptation curves (:class:`compenv.eval.adaptation.AdaptationReport`): mean per kind and each task."""
    series = []
    for i, (task, rows) in enumerate(adaptation.curves.items()):
        pts = [(r["budget"], r.get("score", r.get("success")), *r["ci"]) for r in rows]
        series.append((f"{task} ({adaptation.kind(task)})", _palette(i), pts))
    return H.curves_svg(series, "adaptation steps", f"{adaptation.metric} (95% CI)")


def _palette(i: int) -> str:
    return ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#17becf")[i % 8]


def learning_curve_points(run_dir: str | os.PathLike) -> dict[str, list[tuple[float, float, None, None]]]:
    """``{phase: [(env steps, mean score over the phase's tasks, None, None)]}`` from a training run's
    periodic evaluation reports (``RUN/evals/stepN-{train,test}.json``, written by ``compenv.evaluate``)."""
    out: dict[str, list[tuple[float, float, None, None]]] = {}
    files = sorted(Path(run_dir, "evals").glob("step*-*.json"))
    if not files:
        raise FileNotFoundError(f"{os.fspath(run_dir)!r} has no evaluation reports (evals/stepN-train.json)")
    for file in files:
        step, _, phase = file.stem[4:].partition("-")
        if not step.isdigit() or phase not in ("train", "test"):
            continue
        report = Report.from_json(file)
        scores = [row["score"] for row in report.per_task().values()]
        out.setdefault(phase, []).append((int(step), sum(scores) / len(scores), None, None))
    return out


def report_html(
    report: Report, adaptation: Any = None, learning: dict[str, Any] | None = None, video_prefix: str = ""
) -> str:
    """The report as one HTML page (see the module's docstring). ``adaptation``: an adaptation report;
    ``learning``: ``{run name: learning_curve_points(run)}``; ``video_prefix``: the path from the page's
    folder to the folder the report's video paths are relative to (the report file's)."""
    stamp = report.stamp
    name = stamp.get("agent_name") or stamp.get("agent", "agent")
    agg = report.aggregates()
    label = METRIC_AXIS_LABELS[report.metric]
    group_rows = [
        [g, str(a["tasks"]), _fmt(a["mean"]), _ci(a["mean_ci"]), _fmt(a["iqm"]), _ci(a["iqm_ci"])]
        for g, a in ((g, agg[g]) for g in (*GROUPS, "test") if g in agg)
    ]
    parts = [
        f"<h1>{H.esc(name)} on split <code>{H.esc(report.split['name'])}</code></h1>",
        f'<p class="note">{len(report.episodes)} episodes; seeds {H.esc(", ".join(map(str, report.seeds)))}; '
        f"runs {len(report.runs)}; scored by {H.esc(label)}.</p>",
        '<ul class="note">' + "".join(f"<li>{H.esc(line)}</li>" for line in report.notes()) + "</ul>",
        f'<section id="heatmap"><h2>{H.esc(label)} per token pair</h2>{heatmap_svg(report)}</section>',
        f"<h2>Aggregates ({H.esc(label)} over tasks, 95% bootstrap CI)</h2>",
        H.table(["group", "tasks", "mean", "mean CI", "IQM", "IQM CI"], group_rows),
    ]
    if "gap" in agg:
        parts.append(
            H.table(
                ["kind", "difference (kind - train)", "95% CI", "ratio (kind / train)", "95% CI"],
                [
                    [k, _fmt(g["difference"]), _ci(g["difference_ci"]), _fmt(g["ratio"]), _ci(g["ratio_ci"])]
                    for k, g in agg["gap"].items()
                ],
            )
        )
    parts += [
        f'<section id="tasks"><h2>Per task</h2>{task_bars_svg(report)}</section>',
        f'<section id="tokens"><h2>Per token</h2>{token_bars_svg(report)}</section>',
    ]
    if learning:
        series = []
        for i, (run, phases) in enumerate(learning.items()):
            for j, (phase, pts) in enumerate(sorted(phases.items())):
                series.append((f"{run} {phase}", _palette(2 * i + j), pts))
        parts.append(
            f'<section id="learning"><h2>Learning curves</h2>{H.curves_svg(series, "env steps", label)}</section>'
        )
    if adaptation is not None:
        parts.append(f'<section id="adaptation"><h2>Adaptation curves</h2>{adaptation_svg(adaptation)}</section>')
    videos = getattr(report, "videos", None) or {}
    if videos:
        items = "".join(
            f"<li>{H.esc(task)}: "
            + ", ".join(f'<a href="{H.esc(_join(video_prefix, p))}">{H.esc(Path(p).name)}</a>' for p in paths)
            + "</li>"
            for task, paths in videos.items()
        )
        parts.append(f'<section id="videos"><h2>Videos</h2><ul>{items}</ul></section>')
    per_task = report.per_task()
    parts.append("<h2>Per task table</h2>")
    parts.append(
        H.table(
            ["task", "kind", report.metric_label, "95% CI", "mean return", "episodes"],
            [
                [t, r["kind"], _fmt(r["score"]), _ci(r["ci"]), f"{r['mean_return']:.1f}", str(r["episodes"])]
                for t, r in per_task.items()
            ],
        )
    )
    stamp_rows = [[k, json.dumps(v, default=str)] for k, v in stamp.items()]
    parts += ["<h2>Stamp</h2>", H.table(["key", "value"], stamp_rows)]
    return H.page(f"{name} on {report.split['name']}", "\n".join(parts))


def _join(prefix: str, path: str) -> str:
    return path if not prefix or Path(path).is_absolute() else Path(prefix, path).as_posix()


def write_report_html(
    report: Report, path: str | os.PathLike, source_dir: str | os.PathLike | None = None, **kwargs: Any
) -> Path:
    """Write :func:`report_html` to ``path`` atomically; the report's video links, relative to
    ``source_dir`` (the folder of the report file that lists them), are made relative to the page's folder."""
    from compenv.io import atomic_write_text

    prefix = os.path.relpath(source_dir, Path(path).parent) if source_dir is not None else ""
    return atomic_write_text(path, report_html(report, video_prefix="" if prefix == "." else prefix, **kwargs))
