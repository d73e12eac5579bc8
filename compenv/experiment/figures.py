"""An experiment's figures: training curves, adaptation curves and aggregate intervals, per agent (PNG).

Drawn from the numbers :mod:`compenv.experiment.outputs` reads and computes; bands are the mean
over seeds +- :func:`compenv.eval.stats.std_over_seeds`, intervals the reports' 95% CIs.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from compenv.eval.plots import KIND_COLOURS
from compenv.eval.report import METRIC_AXIS_LABELS, Report
from compenv.eval.stats import std_over_seeds
from compenv.experiment.schema import Experiment
from compenv.io import pyplot, write_png

AGENT_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink")


def _band(ax: Any, xs: list[int], by_seed: list[dict[int, float]], colour: str, label: str, style: str = "-") -> None:
    """Mean over seeds at each x with a band of one standard deviation (seeds that reached that x)."""
    mean, lo, hi, used = [], [], [], []
    for x in xs:
        vals = [s[x] for s in by_seed if x in s and s[x] is not None and math.isfinite(s[x])]
        if not vals:
            continue
        m, sd = float(np.mean(vals)), std_over_seeds(vals)
        used.append(x)
        mean.append(m)
        lo.append(m - sd)
        hi.append(m + sd)
    if not used:
        return
    ax.plot(used, mean, style, color=colour, label=label, marker="o", markersize=2.5, linewidth=1.4)
    ax.fill_between(used, lo, hi, color=colour, alpha=0.18, linewidth=0)


def _colours(exp: Experiment) -> dict[str, str]:
    return {a: AGENT_COLOURS[i % len(AGENT_COLOURS)] for i, a in enumerate(exp.agents)}


def metric_label(metric: str | None) -> str:
    """What a metric's value is called on an axis or in a table (``score`` where the metric is unknown)."""
    return METRIC_AXIS_LABELS.get(metric, "score" if metric is None else str(metric))


def training_figures(exp: Experiment, data: dict[str, Any], out: Path) -> dict[str, Path]:
    """``training.png`` (mean over tasks, per phase, bands over seeds) and ``training-per-task.png``."""
    plt = pyplot()
    colours, curves, label = _colours(exp), data["curves"], metric_label(data["metric"])
    files = {}
    phases = [p for p in ("train", "test") if any(p in c for c in curves.values())]
    fig, axes = plt.subplots(1, len(phases), figsize=(5 * len(phases), 3.4), squeeze=False)
    for ax, phase in zip(axes[0], phases, strict=True):
        for agent, by_phase in curves.items():
            seeds = by_phase.get(phase, {})
            xs = sorted({x for s in seeds.values() for x in s})
            _band(ax, xs, [{x: v["mean"] for x, v in s.items()} for s in seeds.values()], colours[agent], agent)
        ax.set_xlabel("environment steps (all train tasks)")
        ax.set_ylabel(f"{label}, mean over tasks")
        ax.set_title(f"{phase} tasks{' (zero-shot during training)' if phase == 'test' else ''}", fontsize=9)
        if data["metric"] == "success":
            ax.set_ylim(-0.02, 1.02)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.suptitle(f"{exp.name}: training, mean and ±1 std over {len(exp.seeds)} seeds", fontsize=9, y=1.02)
    files["training"] = write_png(fig, out / "training.png", bbox_inches="tight")
    tasks = sorted(
        {t for c in curves.values() for s in c.get("train", {}).values() for v in s.values() for t in v["tasks"]}
    )
    if tasks:
        cols = min(4, len(tasks))
        rows = math.ceil(len(tasks) / cols)
        fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.5 * rows), squeeze=False)
        for ax, task in zip(axes.flat, tasks, strict=False):
            for agent, by_phase in curves.items():
                seeds = by_phase.get("train", {})
                xs = sorted({x for s in seeds.values() for x in s})
                per_seed = [{x: v["tasks"].get(task) for x, v in s.items()} for s in seeds.values()]
                _band(ax, xs, per_seed, colours[agent], agent)
            ax.set_title(task, fontsize=8)
            ax.tick_params(labelsize=6)
            if data["metric"] == "success":
                ax.set_ylim(-0.02, 1.02)
        for ax in list(axes.flat)[len(tasks) :]:
            ax.axis("off")
        axes.flat[0].legend(fontsize=6)
        fig.tight_layout()
        fig.suptitle(f"{exp.name}: training, per train task ({label}; bands: ±1 std over seeds)", fontsize=9, y=1.02)
        files["training_per_task"] = write_png(fig, out / "training-per-task.png", bbox_inches="tight")
    return files


def adaptation_figures(exp: Experiment, summary: dict[str, Any], metric: str, out: Path) -> dict[str, Path]:
    """``adaptation.png`` (one panel per test task, titled by kind) and ``adaptation-kinds.png``."""
    plt = pyplot()
    colours, label, files = _colours(exp), metric_label(metric), {}
    tasks = exp.tested_tasks
    cols = min(3, len(tasks))
    rows = math.ceil(len(tasks) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.4 * cols, 2.7 * rows), squeeze=False)
    for ax, task in zip(axes.flat, tasks, strict=False):
        kind = exp.split.kind(task)
        for agent, s in summary.items():
            row = s["per_task"][task]
            per_seed = [
                {b: row["score"][i]["values"][k] for i, b in enumerate(row["budgets"])}
                for k in range(row["auc"]["seeds"])
            ]
            _band(ax, row["budgets"], per_seed, colours[agent], agent)
        ax.set_title(f"{task} ({kind})", fontsize=8, color=KIND_COLOURS.get(kind, "black"))
        ax.tick_params(labelsize=6)
        if metric == "success":
            ax.set_ylim(-0.02, 1.02)
    for ax in list(axes.flat)[len(tasks) :]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=6)
    fig.supxlabel("adaptation environment steps on the task", fontsize=8)
    fig.supylabel(label, fontsize=8)
    fig.tight_layout()
    fig.suptitle(
        f"{exp.name}: adaptation per test task (blue: recombination, red: novel; ±1 std over seeds)", fontsize=9, y=1.02
    )
    files["adaptation"] = write_png(fig, out / "adaptation.png", bbox_inches="tight")
    kinds = [k for k in ("recombination", "novel") if any(k in s["per_kind"] for s in summary.values())]
    fig, axes = plt.subplots(1, len(kinds), figsize=(4.4 * len(kinds), 3.2), squeeze=False)
    for ax, kind in zip(axes[0], kinds, strict=True):
        for agent, s in summary.items():
            row = s["per_kind"].get(kind)
            if row is None:
                continue
            per_seed = [
                {b: row["score"][i]["values"][k] for i, b in enumerate(row["budgets"])}
                for k in range(row["auc"]["seeds"])
            ]
            _band(ax, row["budgets"], per_seed, colours[agent], agent)
        ax.set_title(
            f"{kind} test tasks (mean over {len(next(iter(summary.values()))['per_kind'][kind]['tasks'])})", fontsize=9
        )
        ax.set_xlabel("adaptation environment steps")
        ax.set_ylabel(label)
        if metric == "success":
            ax.set_ylim(-0.02, 1.02)
        ax.legend(fontsize=7)
    files["adaptation_kinds"] = write_png(fig, out / "adaptation-kinds.png", bbox_inches="tight")
    return files


def aggregate_figure(merged: dict[str, Report], adapt: dict[str, Any], metric: str | None, out: Path) -> Path:
    """rliable-style interval estimates: IQM and mean with 95% stratified-bootstrap CIs per agent and group
    (final training evaluation), and the IQM of the adapted scores (final budget) per test kind."""
    plt = pyplot()
    groups = ["train", "recombination", "novel", "test"]
    panels = [("IQM", "iqm"), ("mean", "mean")]
    has_adapt = bool(adapt)
    n = len(panels) + has_adapt
    height = 0.8 + 0.3 * len(groups) * max(1, len(merged))
    fig, axes = plt.subplots(1, n, figsize=(5.2 * n, height), squeeze=False)
    fig.subplots_adjust(wspace=0.9)
    agents = list(merged) or list(adapt)
    colours = {a: AGENT_COLOURS[i % len(AGENT_COLOURS)] for i, a in enumerate(agents)}
    aggs = {a: r.aggregates() for a, r in merged.items()}
    for ax, (title, key) in zip(axes[0], panels, strict=False):
        rows = [
            [
                (f"{g}: {a}", colours[a], aggs[a][g][key], aggs[a][g][f"{key}_ci"])
                for a in agents
                if g in aggs.get(a, {})
            ]
            for g in groups
        ]
        _interval_panel(ax, rows, f"{title} after training (95% CI)", metric_label(metric))
    if has_adapt:
        per_kind = {a: adapt.get(a, {}).get("per_kind", {}) for a in agents}
        rows = [
            [
                (f"{kind}: {a}", colours[a], pk[kind]["iqm"]["iqm"], pk[kind]["iqm"]["ci"])
                for a, pk in per_kind.items()
                if pk.get(kind) is not None
            ]
            for kind in ("recombination", "novel")
        ]
        _interval_panel(axes[0][-1], rows, "IQM after adaptation, final budget (95% CI)", metric_label(metric))
    return write_png(fig, out / "aggregates.png", bbox_inches="tight")


def _interval_panel(ax, groups: list[list[tuple[str, Any, float, Any]]], title: str, xlabel: str) -> None:
    """One panel of horizontal 95% intervals: ``groups`` of ``(label, colour, estimate, (lo, hi))`` rows,
    top to bottom, a gap between groups."""
    ticks, labels, y = [], [], 0.0
    for rows in groups:
        for label, colour, estimate, (lo, hi) in rows:
            ax.plot([lo, hi], [y, y], color=colour, linewidth=6, alpha=0.5, solid_capstyle="butt")
            ax.plot([estimate], [y], "|", color="black", markersize=10)
            ticks.append(y)
            labels.append(label)
            y += 1
        y += 0.6
    ax.set_yticks(ticks, labels, fontsize=7)
    ax.margins(y=0.15)
    ax.invert_yaxis()
    ax.set_title(title, fontsize=9)
    ax.set_xlabel(xlabel, fontsize=8)
