"""Learning curves of training runs (``wm3c train``, ``mtsac train``): mean success (or return) on
train and test tasks, per task, from the runs' periodic evaluation reports.

Runs are grouped by label (``LABEL=RUN``; without a label, the run's variant from its config, e.g.
``wm3c`` or ``dreamerv3``); a group's curve is the mean over its runs at each evaluated step with a
band from the lowest to the highest run, so several seeds of one agent draw as one line with
its spread and several agents overlay. ``references`` (a folder written by ``compenv references``)
adds the reference agents as horizontal lines: random, the best single and per-task constant
action and the planner on CompSynth, random and the expert on CompMW.
"""

from __future__ import annotations

import json
import os
from collections import defaultdict
from pathlib import Path

import numpy as np

from agents.common import RunDir
from agents.wm3c.config import wm3c_config_from_dict
from compenv.io import pyplot, write_png

__all__ = ["REFERENCE_LINES", "load_curves", "load_reference_lines", "plot_runs"]

#: the references drawn as lines (of those a ``compenv references`` folder holds), with their style
REFERENCE_LINES: dict[str, tuple[str, str]] = {
    "random": ("dimgray", ":"),
    "constant:single": ("tab:brown", "--"),
    "constant:per-task": ("tab:olive", "--"),
    "planner": ("black", "-."),
    "expert": ("black", "-."),
}


def _label(spec: str) -> tuple[str, Path]:
    label, sep, path = spec.partition("=")
    if sep and not Path(spec).exists():
        return label, Path(path)
    run = RunDir.open(spec)
    if run.info().get("agent") == "wm3c":
        return wm3c_config_from_dict(run.config()).variant, Path(spec)
    return str(run.info().get("agent")), Path(spec)


def _evaluations(path: Path) -> list[tuple[int, str, dict]]:
    """``(env steps, phase, report)`` of every periodic evaluation report under ``path/evals``."""
    out = []
    for file in sorted((path / "evals").glob("step*-*.json")):
        step, _, phase = file.stem[4:].partition("-")
        if step.isdigit() and phase in ("train", "test"):
            out.append((int(step), phase, json.loads(file.read_text())))
    return out


def load_curves(specs: list[str], metric: str) -> dict[str, dict[str, dict[int, list[float]]]]:
    """``{label: {key: {step: [value per run]}}}`` for keys ``train``, ``test`` and ``task/NAME``.

    Read from the runs' periodic evaluation reports (``evals/stepN-{train,test}.json``, written by
    ``compenv.evaluate``), so that runs of any agent of the project (``wm3c``, ``mtsac``) overlay: a
    phase's value is the mean over its tasks of the per-task success rate or mean return."""
    field = {"success": "success", "return": "mean_return"}[metric]
    out: dict[str, dict[str, dict[int, list[float]]]] = defaultdict(lambda: defaultdict(lambda: defaultdict(list)))
    for spec in specs:
        label, path = _label(spec)
        RunDir.open(path)
        found = False
        for step, phase, report in _evaluations(path):
            per_task = {t: v.get(field) for t, v in report["summary"]["per_task"].items()}
            if not per_task or any(v is None for v in per_task.values()):
                continue
            out[label][phase][step].append(float(np.mean(list(per_task.values()))))
            for task, value in per_task.items():
                out[label]["task/" + task][step].append(float(value))
            found = True
        if not found:
            raise ValueError(
                f"run {str(path)!r} has no evaluation reports with {metric!r} under evals/ "
                "(was it trained with eval_every > 0?)"
            )
    return out


def load_reference_lines(folder: str | os.PathLike, specs: list[str]) -> dict[str, dict[str, float]]:
    """``{key: {name: value}}`` for keys ``train``, ``test`` and ``task/NAME``, from ``compenv references``.

    Each line is the reference's mean over the phase's tasks of its per-task mean score (as the
    curves are). The references must have met the runs' evaluation episodes: the same split,
    environment settings and evaluation seed (checked against each run's first evaluation report).
    """
    from compenv.eval.report import Report, ReportError, check_compatible

    folder = Path(folder)
    index_path = folder / "references.json"
    if not index_path.is_file():
        raise ValueError(f"{str(folder)!r} holds no references.json: write it with `compenv references --out DIR`")
    index = json.loads(index_path.read_text())
    runs = {phase: report for spec in specs for _, phase, report in _evaluations(_label(spec)[1])}
    out: dict[str, dict[str, float]] = defaultdict(dict)
    for phase, files in index["files"].items():
        for name, file in files.items():
            if name not in REFERENCE_LINES:
                continue
            ref = Report.from_json(folder / file)
            if phase in runs:
                run = Report.from_dict(runs[phase], source=f"the runs' {phase} evaluation")
                try:
                    check_compatible(run, ref, "normalize", role=name)
                except ReportError as err:
                    raise ValueError(f"{folder / file}: {err}") from None
                if ref.seeds != run.seeds:
                    raise ValueError(
                        f"{folder / file}: the {name} reference ran on evaluation seeds {ref.seeds}, the runs' "
                        f"evaluations on {run.seeds}: rerun `compenv references --seed {run.seeds[0]}`"
                    )
            per_task = {t: float(v.mean()) for t, v in ref.score_matrix().items()}
            out[phase][name] = float(np.mean(list(per_task.values())))
            for task, value in per_task.items():
                out["task/" + task][name] = value
    return out


def _metric(specs: list[str], metric: str) -> str:
    """``auto``: return for CompSynth runs (no success there), success for Meta-World."""
    if metric != "auto":
        return metric
    _, path = _label(specs[0])
    reports = _evaluations(path)
    if not reports:
        raise ValueError(
            f"run {str(path)!r} has no evaluation reports under evals/ (was it trained with eval_every > 0?)"
        )
    return "return" if reports[0][2]["split"]["family"] == "synthetic" else "success"


def tasks_figure_path(out: str | os.PathLike) -> Path:
    """Where :func:`plot_runs` draws the per-task curves of the figure ``out``: ``NAME-tasks.png`` beside it."""
    out = Path(out)
    return out.with_name(out.stem + "-tasks" + out.suffix)


def plot_runs(
    specs: list[str], out: str | os.PathLike, metric: str = "auto", references: str | os.PathLike | None = None
) -> list[Path]:
    """Draw the mean train/test curve (``out``) and the per-task curves (``out`` with ``-tasks``).

    ``references``: a ``compenv references`` folder, drawn as horizontal lines in every panel.
    """
    plt = pyplot()
    metric = _metric(specs, metric)
    curves = load_curves(specs, metric)
    lines = load_reference_lines(references, specs) if references is not None else {}
    if lines and metric != _metric(specs, "auto"):
        raise ValueError(f"the references score the runs' own metric; drawn by {metric!r} they would not match")
    out = Path(out)
    written = []

    def band(ax, series: dict[int, list[float]], label: str, color) -> None:
        steps = np.array(sorted(series))
        vals = [np.asarray(series[s]) for s in steps]
        mean = np.array([v.mean() for v in vals])
        ax.plot(steps, mean, color=color, label=label, lw=1.5)
        if max(len(v) for v in vals) > 1:
            ax.fill_between(steps, [v.min() for v in vals], [v.max() for v in vals], color=color, alpha=0.2)

    def reference(ax, key: str, legend: bool) -> None:
        for name, value in lines.get(key, {}).items():
            color, style = REFERENCE_LINES[name]
            ax.axhline(value, color=color, ls=style, lw=1.0, label=name if legend else None)

    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    phases = [p for p in ("train", "test") if any(p in c for c in curves.values())]
    fig, axes = plt.subplots(1, len(phases), figsize=(5 * len(phases), 3.4), squeeze=False)
    for ax, phase in zip(axes[0], phases, strict=True):
        for i, (label, keys) in enumerate(curves.items()):
            if phase in keys:
                n = max(len(v) for v in keys[phase].values())
                band(ax, keys[phase], f"{label} ({n} run{'s' * (n > 1)})", colors[i % len(colors)])
        reference(ax, phase, legend=True)
        ax.set_title(f"{phase} tasks: mean {metric}")
        ax.set_xlabel("env steps")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    written.append(write_png(fig, out))
    tasks = sorted({k[5:] for keys in curves.values() for k in keys if k.startswith("task/")})
    if tasks:
        cols = min(4, len(tasks))
        n_rows = (len(tasks) + cols - 1) // cols
        fig, axes = plt.subplots(n_rows, cols, figsize=(3.3 * cols, 2.4 * n_rows), squeeze=False)
        for ax, task in zip(axes.flat, tasks, strict=False):
            for i, (label, keys) in enumerate(curves.items()):
                if f"task/{task}" in keys:
                    band(ax, keys[f"task/{task}"], label, colors[i % len(colors)])
            reference(ax, f"task/{task}", legend=ax is axes.flat[0])
            ax.set_title(task, fontsize=9)
            ax.tick_params(labelsize=7)
            ax.grid(alpha=0.3)
        for ax in list(axes.flat)[len(tasks) :]:
            ax.set_visible(False)
        axes.flat[0].legend(fontsize=7)
        fig.tight_layout()
        written.append(write_png(fig, tasks_figure_path(out)))
    return written
