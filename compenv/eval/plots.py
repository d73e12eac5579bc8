"""Report files a researcher can put in a paper: a markdown summary and its plots (PNG)."""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from compenv.eval.report import GROUPS, METRIC_AXIS_LABELS, Report, ReportError
from compenv.eval.tables import markdown_table
from compenv.io import atomic_write_text, pyplot, write_png
from compenv.tasks.catalog import get_family

KIND_COLOURS = {"train": "tab:gray", "recombination": "tab:blue", "novel": "tab:red"}
KIND_MARKS = {"train": "T", "recombination": "R", "novel": "N"}


def _axis_label(report: Report) -> str:
    return METRIC_AXIS_LABELS[report.metric]


def token_heatmap(report: Report, path: str | os.PathLike) -> Path:
    """Verb x object grid of the score (success, return or normalized score); each evaluated cell marked
    T (train), R (recombination) or N (novel); hatched cells are combinations that the split does not evaluate."""
    plt = pyplot()
    family = get_family(report.split.get("family", "metaworld"))
    comps = list(family.components)
    if len(comps) != 2:
        raise ValueError(f"the heatmap needs two language components, family {family.name!r} has {comps}")
    per_task = report.per_task()
    rows_c, cols_c = comps
    cells: dict[tuple[str, str], list[tuple[float, str]]] = {}
    for task, row in per_task.items():
        tokens = report.split["tokens"][task]
        cells.setdefault((tokens[rows_c], tokens[cols_c]), []).append((row["score"], row["kind"]))
    rows = [t for t in family.components[rows_c] if any(k[0] == t for k in cells)]
    cols = [t for t in family.components[cols_c] if any(k[1] == t for k in cells)]
    grid = np.full((len(rows), len(cols)), np.nan)
    for (r, c), vals in cells.items():
        grid[rows.index(r), cols.index(c)] = np.mean([v for v, _ in vals])
    fig, ax = plt.subplots(figsize=(0.55 * len(cols) + 2.5, 0.45 * len(rows) + 1.8))
    ax.set_facecolor("white")
    vmin, vmax = (0, 1) if report.metric == "success" else (np.nanmin(grid), np.nanmax(grid))
    # one hatched rectangle under the whole grid shows through the cells the image leaves out (NaN):
    # the combinations the split does not evaluate (a patch per cell costs as much as the rest of the plot)
    ax.add_patch(
        plt.Rectangle((-0.5, -0.5), len(cols), len(rows), fill=False, hatch="///", color="lightgray", lw=0, zorder=0)
    )
    image = ax.imshow(np.ma.masked_invalid(grid), cmap="viridis", vmin=vmin, vmax=vmax, aspect="auto", zorder=1)
    for i in range(len(rows)):
        for j in range(len(cols)):
            vals = cells.get((rows[i], cols[j]))
            if vals is None:
                continue
            kinds = "".join(sorted({KIND_MARKS[k] for _, k in vals}))
            value = grid[i, j]
            ax.text(
                j,
                i,
                f"{kinds}\n{value:.2f}",
                ha="center",
                va="center",
                fontsize=6.5,
                color="white" if value < vmin + 0.6 * (vmax - vmin) else "black",
            )
            if any(k != "train" for _, k in vals):
                kind = next(k for _, k in vals if k != "train")
                ax.add_patch(
                    plt.Rectangle((j - 0.48, i - 0.48), 0.96, 0.96, fill=False, lw=2, edgecolor=KIND_COLOURS[kind])
                )
    ax.set_xticks(range(len(cols)), cols, rotation=60, ha="right", fontsize=8)
    ax.set_yticks(range(len(rows)), rows, fontsize=8)
    ax.set_xlabel(cols_c)
    ax.set_ylabel(rows_c)
    ax.set_title(
        f"{report.metric_label} per ({rows_c}, {cols_c}): T train, R recombination, N novel; hatched: not evaluated",
        fontsize=8,
    )
    fig.colorbar(image, ax=ax, fraction=0.03, label=_axis_label(report))
    return write_png(fig, path, dpi=110, bbox_inches="tight")


def task_bars(report: Report, path: str | os.PathLike) -> Path:
    """The score (success rate, mean return or normalized score) per task with its 95% CI, coloured by kind.

    Each score is also a dot of its kind's colour, so that a score of 0 (a bar of no height) still
    shows; the legend (the kinds present) sits above the axes, where it covers no bar.
    """
    fig = _task_bars_figure(report)
    return write_png(fig, path, dpi=110, bbox_inches="tight")


def _task_bars_figure(report: Report) -> Any:
    plt = pyplot()
    per_task = report.per_task()
    order = sorted(per_task, key=lambda t: (GROUPS.index(per_task[t]["kind"]), t))
    values = np.array([per_task[t]["score"] for t in order])
    lo = np.array([per_task[t]["ci"][0] for t in order])
    hi = np.array([per_task[t]["ci"][1] for t in order])
    kinds = [per_task[t]["kind"] for t in order]
    colours = [KIND_COLOURS[k] for k in kinds]
    fig, ax = plt.subplots(figsize=(max(6, 0.35 * len(order) + 1.5), 3.6))
    x = np.arange(len(order))
    yerr = np.vstack([np.clip(values - lo, 0, None), np.clip(hi - values, 0, None)])
    ax.bar(x, values, color=colours, alpha=0.85, yerr=np.nan_to_num(yerr), capsize=2)
    ax.scatter(x, values, c=colours, s=22, edgecolors="black", linewidths=0.5, zorder=3, clip_on=False)
    ax.set_xticks(x, order, rotation=70, ha="right", fontsize=7)
    if report.metric == "success":
        ax.set_ylim(-0.04, 1.05)  # a score of 0 sits just above the axis, not on it
    ax.axhline(0, color="black", lw=0.6)
    ax.set_ylabel(f"{_axis_label(report)} (95% CI)")
    present = [k for k in KIND_COLOURS if k in kinds]
    handles = [plt.Rectangle((0, 0), 1, 1, color=KIND_COLOURS[k]) for k in present]
    ax.legend(
        handles, present, fontsize=7, loc="lower right", bbox_to_anchor=(1.0, 1.01), ncol=len(present), frameon=False
    )
    ax.set_title(f"{report.stamp.get('agent_name') or report.stamp.get('agent', 'agent')} on {report.split['name']}",
                 fontsize=9, loc="left")  # fmt: skip
    return fig


def token_bars(report: Report, path: str | os.PathLike) -> Path:
    """The score of the train tasks vs the test tasks containing each token, one panel per component.

    A side no task of the report is on (a test-only or train-only report) is not drawn; the panels
    are laid out so that each panel's rotated token names clear the panel below.
    """
    fig = _token_bars_figure(report)
    return write_png(fig, path, dpi=110, bbox_inches="tight")


def _token_bars_figure(report: Report) -> Any:
    plt = pyplot()
    per_token = report.per_token()
    label = report.metric_label
    kinds = {report.kind(t) for t in report.tasks}
    sides = [
        (side, colour)
        for side, colour, present in (
            ("train", KIND_COLOURS["train"], "train" in kinds),
            ("test", KIND_COLOURS["recombination"], bool(kinds - {"train"})),
        )
        if present
    ]
    width = 0.8 / len(sides)
    fig, axes = plt.subplots(len(per_token), 1, figsize=(9, 3.0 * len(per_token)), squeeze=False, layout="constrained")
    for ax, (comp, toks) in zip(axes[:, 0], per_token.items(), strict=True):
        names = list(toks)
        x = np.arange(len(names))
        for i, (side, colour) in enumerate(sides):
            offset = (i - (len(sides) - 1) / 2) * width
            vals = [toks[n][f"{side}_{label}"] for n in names]
            ax.bar(x + offset, [0 if v is None else v for v in vals], width=width, color=colour, label=side)
            shown = [(xi + offset, v) for xi, v in zip(x, vals, strict=True) if v is not None]
            if shown:  # a dot at each score: a score of 0 shows too
                ax.scatter(*zip(*shown, strict=True), color=colour, s=14, edgecolors="black", linewidths=0.4,
                           zorder=3, clip_on=False)  # fmt: skip
            for xi, v in zip(x, vals, strict=True):
                if v is None and len(sides) > 1:
                    ax.text(xi + offset, 0.02, "-", ha="center", fontsize=7)
        ax.set_xticks(x, names, rotation=50, ha="right", rotation_mode="anchor", fontsize=7)
        if report.metric == "success":
            ax.set_ylim(-0.04, 1.05)
        ax.axhline(0, color="black", lw=0.6)
        ax.set_ylabel(f"{label} ({comp})")
        ax.legend(fontsize=7, loc="lower right", bbox_to_anchor=(1.0, 1.0), ncol=len(sides), frameon=False)
    what = " vs ".join(side for side, _ in sides)
    note = " ('-': no such task)" if len(sides) > 1 else ""
    fig.suptitle(f"{what} {label} of the tasks containing each token{note}", fontsize=9)
    return fig


def _fmt(x: Any) -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.2f}"


def _ci(interval: Any) -> str:
    return f"[{_fmt(interval[0])}, {_fmt(interval[1])}]"


def markdown(report: Report, images: dict[str, str]) -> str:
    """The report as markdown: stamp, aggregates with CIs, gap, per-task and per-token tables."""
    stamp = report.stamp
    agg = report.aggregates()
    label = report.metric_label
    lines = [
        f"# {stamp.get('agent', 'agent')} on split `{report.split['name']}`",
        "",
        f"- split digest: `{report.split['digest']}`; phases: {', '.join(stamp.get('phases', []))}; "
        f"seeds: {', '.join(str(s) for s in report.seeds)}; episodes: {len(report.episodes)}",
        f"- environment: `{stamp.get('env_kwargs')}`",
        f"- rendering: {stamp.get('render')}",
        f"- versions: {stamp.get('versions')}",
        f"- date: {stamp.get('date')}",
        f"- runs: {', '.join(str(r) for r in report.runs)}; privileged: {bool(stamp.get('privileged'))}",
        *(f"- {line}" for line in report.notes()),
    ]
    if report.references:
        for role, ref in report.references.items():
            lines.append(f"- {role} reference: {ref['agent']} (seeds {ref['seeds']}; {ref.get('source') or 'no file'})")
    groups = [
        [g, a["tasks"], _fmt(a["mean"]), _ci(a["mean_ci"]), _fmt(a["iqm"]), _ci(a["iqm_ci"])]
        for g, a in ((g, agg[g]) for g in (*GROUPS, "test") if g in agg)
    ]
    lines += [
        "",
        f"## Aggregates ({_axis_label(report)} over tasks, 95% bootstrap CI)",
        "",
        markdown_table(["group", "tasks", "mean", "mean CI", "IQM", "IQM CI"], groups),
    ]
    if "gap" in agg:
        gaps = [
            [kind, _fmt(gap["difference"]), _ci(gap["difference_ci"]), _fmt(gap["ratio"]), _ci(gap["ratio_ci"])]
            for kind, gap in agg["gap"].items()
        ]
        header = ["kind", "difference (kind - train)", "95% CI", "ratio (kind / train)", "95% CI"]
        lines += ["", f"Compositional gap per test kind ({label}):", "", markdown_table(header, gaps)]
    tasks = [
        [task, row["kind"], _fmt(row["score"]), _ci(row["ci"]), f"{row['mean_return']:.1f}", row["episodes"]]
        for task, row in report.per_task().items()
    ]
    header = ["task", "kind", label, "95% CI", "mean return", "episodes"]
    lines += ["", "## Per task", "", markdown_table(header, tasks)]
    lines += ["", f"## Per token ({label} of the train / test tasks containing it)", ""]
    for comp, toks in report.per_token().items():
        header = [comp, f"train {label}", "train tasks", f"test {label}", "test tasks"]
        body = [
            [tok, _fmt(c[f"train_{label}"]), c["train_tasks"], _fmt(c[f"test_{label}"]), c["test_tasks"]]
            for tok, c in toks.items()
        ]
        lines += [markdown_table(header, body), ""]
    lines += ["## Plots", ""] + [f"![{name}]({file})" for name, file in images.items()]
    return "\n".join(lines) + "\n"


def write_report(report: Report, out_dir: str | os.PathLike) -> dict[str, Path]:
    """Write ``report.md``, ``report.json`` and the plots into ``out_dir``: the token heatmap (families
    of two language components only: CompMW's verb x object), the per-task and the per-token bars."""
    if not report.episodes:
        raise ReportError("the report has no episodes: nothing to write (no file was written)")
    # every number first: a report that cannot be summarized fails before any file is written
    report.per_task(), report.per_token(), report.aggregates()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    # report.json first: it marks the folder as this command's (compenv report --out), so that a
    # run interrupted while drawing can be rerun into the same folder
    files = {"json": report.to_json(out / "report.json")}
    if len(get_family(report.split.get("family", "metaworld")).components) == 2:
        files["heatmap"] = token_heatmap(report, out / "heatmap.png")
    files["tasks"] = task_bars(report, out / "tasks.png")
    files["tokens"] = token_bars(report, out / "tokens.png")
    images = {k: files[k].name for k in ("heatmap", "tasks", "tokens") if k in files}
    files["markdown"] = atomic_write_text(out / "report.md", markdown(report, images))
    return files
