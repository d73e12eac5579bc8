"""Report files a researcher can put in a paper: a markdown summary and its plots (PNG)."""

from __future__ import annotations

import io
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from compenv.eval.report import GROUPS, Report
from compenv.io import atomic_write_bytes, atomic_write_text
from compenv.tasks.catalog import get_family

KIND_COLOURS = {"train": "tab:gray", "recombination": "tab:blue", "novel": "tab:red"}
KIND_MARKS = {"train": "T", "recombination": "R", "novel": "N"}


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> Path:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    _pyplot().close(fig)
    return atomic_write_bytes(path, buf.getvalue())


def token_heatmap(report: Report, path: str | os.PathLike) -> Path:
    """Verb x object grid of success; each evaluated cell marked T (train), R (recombination) or N
    (novel); hatched cells are combinations that the split does not evaluate."""
    plt = _pyplot()
    family = get_family(report.split.get("family", "metaworld"))
    comps = list(family.components)
    if len(comps) != 2:
        raise ValueError(f"the heatmap needs two language components, family {family.name!r} has {comps}")
    per_task = report.per_task()
    rows_c, cols_c = comps
    cells: dict[tuple[str, str], list[tuple[float, str]]] = {}
    for task, row in per_task.items():
        tokens = report.split["tokens"][task]
        cells.setdefault((tokens[rows_c], tokens[cols_c]), []).append((row["success"], row["kind"]))
    rows = [t for t in family.components[rows_c] if any(k[0] == t for k in cells)]
    cols = [t for t in family.components[cols_c] if any(k[1] == t for k in cells)]
    grid = np.full((len(rows), len(cols)), np.nan)
    for (r, c), vals in cells.items():
        grid[rows.index(r), cols.index(c)] = np.mean([v for v, _ in vals])
    fig, ax = plt.subplots(figsize=(0.55 * len(cols) + 2.5, 0.45 * len(rows) + 1.8))
    ax.set_facecolor("white")
    image = ax.imshow(np.ma.masked_invalid(grid), cmap="viridis", vmin=0, vmax=1, aspect="auto")
    for i in range(len(rows)):
        for j in range(len(cols)):
            vals = cells.get((rows[i], cols[j]))
            if vals is None:
                ax.add_patch(plt.Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, hatch="///", color="lightgray", lw=0))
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
                color="white" if value < 0.6 else "black",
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
        f"success per ({rows_c}, {cols_c}): T train, R recombination, N novel; hatched: not evaluated", fontsize=8
    )
    fig.colorbar(image, ax=ax, fraction=0.03, label="success rate")
    return _save(fig, Path(path))


def task_bars(report: Report, path: str | os.PathLike) -> Path:
    """Success rate per task with its 95% CI, coloured by kind."""
    plt = _pyplot()
    per_task = report.per_task()
    order = sorted(per_task, key=lambda t: (GROUPS.index(per_task[t]["kind"]), t))
    values = np.array([per_task[t]["success"] for t in order])
    lo = np.array([per_task[t]["ci"][0] for t in order])
    hi = np.array([per_task[t]["ci"][1] for t in order])
    colours = [KIND_COLOURS[per_task[t]["kind"]] for t in order]
    fig, ax = plt.subplots(figsize=(max(6, 0.35 * len(order) + 1.5), 3.6))
    ax.bar(
        range(len(order)),
        values,
        color=colours,
        yerr=np.vstack([np.clip(values - lo, 0, None), np.clip(hi - values, 0, None)]),
        capsize=2,
    )
    ax.set_xticks(range(len(order)), order, rotation=70, ha="right", fontsize=7)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("success rate (95% CI)")
    handles = [plt.Rectangle((0, 0), 1, 1, color=c) for k, c in KIND_COLOURS.items()]
    ax.legend(handles, list(KIND_COLOURS), fontsize=7, loc="upper right")
    ax.set_title(f"{report.stamp.get('agent', 'agent')} on {report.split['name']}", fontsize=9)
    return _save(fig, Path(path))


def token_bars(report: Report, path: str | os.PathLike) -> Path:
    """Success on train tasks vs test tasks containing each token, one panel per component."""
    plt = _pyplot()
    per_token = report.per_token()
    fig, axes = plt.subplots(len(per_token), 1, figsize=(9, 2.8 * len(per_token)), squeeze=False)
    for ax, (comp, toks) in zip(axes[:, 0], per_token.items(), strict=True):
        names = list(toks)
        x = np.arange(len(names))
        for offset, side, colour in (
            (-0.2, "train", KIND_COLOURS["train"]),
            (0.2, "test", KIND_COLOURS["recombination"]),
        ):
            vals = [toks[n][f"{side}_success"] for n in names]
            ax.bar(x + offset, [0 if v is None else v for v in vals], width=0.4, color=colour, label=side)
            for xi, v in zip(x, vals, strict=True):
                if v is None:
                    ax.text(xi + offset, 0.02, "-", ha="center", fontsize=7)
        ax.set_xticks(x, names, rotation=50, ha="right", fontsize=7)
        ax.set_ylim(0, 1.05)
        ax.set_ylabel(f"success ({comp})")
        ax.legend(fontsize=7)
    fig.suptitle("train vs test success of the tasks containing each token ('-': no such task)", fontsize=9)
    return _save(fig, Path(path))


def _fmt(x: Any) -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.2f}"


def markdown(report: Report, images: dict[str, str]) -> str:
    """The report as markdown: stamp, aggregates with CIs, gap, per-task and per-token tables."""
    stamp = report.stamp
    agg = report.aggregates()
    lines = [
        f"# {stamp.get('agent', 'agent')} on split `{report.split['name']}`",
        "",
        f"- split digest: `{report.split['digest']}`; phases: {', '.join(stamp.get('phases', []))}; "
        f"seeds: {', '.join(str(s) for s in report.seeds)}; episodes: {len(report.episodes)}",
        f"- environment: `{stamp.get('env_kwargs')}`",
        f"- rendering: {stamp.get('render')}",
        f"- versions: {stamp.get('versions')}",
        f"- date: {stamp.get('date')}",
        "",
        "## Aggregates (success rate over tasks, 95% bootstrap CI)",
        "",
        "| group | tasks | mean | mean CI | IQM | IQM CI |",
        "|---|---|---|---|---|---|",
    ]
    for g in (*GROUPS, "test"):
        if g in agg:
            a = agg[g]
            lines.append(
                f"| {g} | {a['tasks']} | {_fmt(a['mean'])} | [{_fmt(a['mean_ci'][0])}, {_fmt(a['mean_ci'][1])}] "
                f"| {_fmt(a['iqm'])} | [{_fmt(a['iqm_ci'][0])}, {_fmt(a['iqm_ci'][1])}] |"
            )
    if "gap" in agg:
        lines += [
            "",
            f"Compositional gap (test success / train success): **{_fmt(agg['gap']['test_over_train'])}** "
            f"[{_fmt(agg['gap']['ci'][0])}, {_fmt(agg['gap']['ci'][1])}]",
        ]
    lines += [
        "",
        "## Per task",
        "",
        "| task | kind | success | 95% CI | mean return | episodes |",
        "|---|---|---|---|---|---|",
    ]
    for task, row in report.per_task().items():
        lines.append(
            f"| {task} | {row['kind']} | {_fmt(row['success'])} | [{_fmt(row['ci'][0])}, {_fmt(row['ci'][1])}] "
            f"| {row['mean_return']:.1f} | {row['episodes']} |"
        )
    lines += ["", "## Per token (success of the train / test tasks containing it)", ""]
    for comp, toks in report.per_token().items():
        lines += [f"| {comp} | train success | train tasks | test success | test tasks |", "|---|---|---|---|---|"]
        for tok, c in toks.items():
            lines.append(
                f"| {tok} | {_fmt(c['train_success'])} | {c['train_tasks']} | {_fmt(c['test_success'])} "
                f"| {c['test_tasks']} |"
            )
        lines.append("")
    lines += ["## Plots", ""] + [f"![{name}]({file})" for name, file in images.items()]
    return "\n".join(lines) + "\n"


def write_report(report: Report, out_dir: str | os.PathLike) -> dict[str, Path]:
    """Write ``report.md``, ``report.json`` and the three plots into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = {
        "heatmap": token_heatmap(report, out / "heatmap.png"),
        "tasks": task_bars(report, out / "tasks.png"),
        "tokens": token_bars(report, out / "tokens.png"),
    }
    files["json"] = report.to_json(out / "report.json")
    files["markdown"] = atomic_write_text(
        out / "report.md", markdown(report, {k: files[k].name for k in ("heatmap", "tasks", "tokens")})
    )
    return files
