"""An experiment's outputs, read from its jobs' protocol files: merged reports, figures, tables, an index.

Everything is computed from the report JSONs the agents wrote through the protocol
(``compenv.evaluate`` / ``compenv.evaluate_adaptation``):

- training: each run's periodic evaluations (``run/evals/stepN-{train,test}.json``) make the curves;
  its final evaluation (``run/eval/{train,test}.json`` where the agent writes one, else the last
  periodic one) the final numbers and the merged report per agent (all seeds: run-level statistics);
- adaptation: each (seed, test task) job's ``adaptation.json`` (score after each budget, AUC).

Written into ``DIR`` (listed in ``DIR/README.md``): ``reports/AGENT/`` (merged report: markdown,
JSON, per-task, per-token and heatmap plots), ``comparisons/X-vs-Y/`` (probability of improvement,
paired differences, performance profiles), ``figures/`` (drawn by :mod:`compenv.experiment.figures`:
training curves, mean and per task; adaptation curves per test task and per kind; aggregate IQM /
mean intervals), ``results.md`` and ``results.json`` (final and area-under-curve numbers, mean and
spread over seeds).
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from compenv.eval.adaptation import AdaptationReport
from compenv.eval.compare import compare, comparison_markdown, profile_plot
from compenv.eval.plots import write_report
from compenv.eval.report import Report, ReportError
from compenv.eval.stats import iqm_with_ci, spread
from compenv.eval.tables import markdown_table
from compenv.experiment.figures import adaptation_figures, aggregate_figure, metric_label, training_figures
from compenv.experiment.jobs import DONE, Job
from compenv.experiment.schema import Experiment
from compenv.io import atomic_write_text

OUTPUTS_VERSION = 1


# ---------------------------------------------------------------------------------- reading
def _step_files(run: Path) -> dict[str, dict[int, Path]]:
    """``{phase: {step: report file}}`` of a training run: its periodic evaluations, then its final one."""
    out: dict[str, dict[int, Path]] = {"train": {}, "test": {}}
    for path in sorted((run / "evals").glob("step*-*.json")):
        step, phase = path.stem[4:].split("-", 1)
        out.setdefault(phase, {})[int(step)] = path
    return out


def _final_files(run: Path, steps: int) -> dict[str, tuple[int, Path]]:
    """The final evaluation of each phase: ``{phase: (step, file)}``."""
    out = {}
    periodic = _step_files(run)
    for phase in ("train", "test"):
        if (run / "eval" / f"{phase}.json").exists():
            out[phase] = (steps, run / "eval" / f"{phase}.json")
        elif periodic.get(phase):
            step = max(periodic[phase])
            out[phase] = (step, periodic[phase][step])
    return out


def _mean_score(report: Report) -> tuple[float, dict[str, float]]:
    per_task = {t: row["score"] for t, row in report.per_task().items()}
    return float(np.mean(list(per_task.values()))), per_task


def phase_tasks(exp: Experiment, phase: str) -> list[str]:
    """The experiment's tasks of a phase (an agent may evaluate more, e.g. every test task of the split)."""
    return list(exp.train_tasks or exp.split.train) if phase == "train" else exp.tested_tasks


def only_tasks(report: Report, tasks: list[str]) -> Report:
    """``report`` with the episodes of ``tasks`` only (the split's record is kept: kinds, digest)."""
    keep = set(tasks)
    episodes = [e for e in report.episodes if e.task in keep]
    if not episodes:
        raise ReportError(f"{report.stamp.get('source', 'report')}: no episode of the tasks {sorted(keep)}")
    return Report(split=report.split, episodes=episodes, stamp=report.stamp, references=report.references)


def training_curves(exp: Experiment, jobs: list[Job]) -> dict[str, Any]:
    """``{agent: {phase: {seed: {step: {"mean": score, "tasks": {task: score}}}}}}`` and the metric."""
    curves: dict[str, Any] = {}
    metric = None
    for job in (j for j in jobs if j.kind == "train"):
        run = job.run_dir
        files = _step_files(run)
        for phase, (step, path) in _final_files(run, exp.train["steps"]).items():
            files.setdefault(phase, {})[step] = path  # the final evaluation (more episodes) wins
        for phase, by_step in files.items():
            for step, path in sorted(by_step.items()):
                report = only_tasks(Report.from_json(path), phase_tasks(exp, phase))
                metric = metric or report.metric
                mean, per_task = _mean_score(report)
                node = curves.setdefault(job.agent, {}).setdefault(phase, {}).setdefault(job.seed, {})
                node[step] = {"mean": mean, "tasks": per_task}
    return {"metric": metric, "curves": curves}


def final_reports(exp: Experiment, jobs: list[Job]) -> dict[str, list[Report]]:
    """Each agent's final evaluations (train and test phase of every seed), on the experiment's tasks."""
    out: dict[str, list[Report]] = {}
    for job in (j for j in jobs if j.kind == "train"):
        for phase, (_, path) in _final_files(job.run_dir, exp.train["steps"]).items():
            report = only_tasks(Report.from_json(path), phase_tasks(exp, phase))
            report.stamp["source"] = str(path)
            out.setdefault(job.agent, []).append(report)
    return out


def adaptation_results(jobs: list[Job]) -> dict[str, dict[int, dict[str, AdaptationReport]]]:
    """``{agent: {seed: {task: AdaptationReport}}}``."""
    out: dict[str, dict[int, dict[str, AdaptationReport]]] = {}
    for job in (j for j in jobs if j.kind == "adapt"):
        report = AdaptationReport.from_json(job.run_dir / "adaptation.json")
        out.setdefault(job.agent, {}).setdefault(job.seed, {})[job.task] = report
    return out


# ---------------------------------------------------------------------------------- numbers
def adaptation_summary(exp: Experiment, adapt: dict[str, dict[int, dict[str, AdaptationReport]]]) -> dict[str, Any]:
    """Per agent: per task and per kind, the score at each budget and the AUC, mean and std over seeds."""
    out: dict[str, Any] = {}
    for agent, seeds in adapt.items():
        per_task: dict[str, Any] = {}
        kinds: dict[str, list[str]] = {}
        for task in exp.tested_tasks:
            kinds.setdefault(exp.split.kind(task), []).append(task)
            rows = {s: seeds[s][task].curves[task] for s in seeds if task in seeds[s]}
            budgets = [r["budget"] for r in next(iter(rows.values()))]
            per_task[task] = {
                "kind": exp.split.kind(task),
                "budgets": budgets,
                "score": [spread([float(rows[s][i]["score"]) for s in rows]) for i in range(len(budgets))],
                "auc": spread([AdaptationReport.area_under_curve(rows[s]) for s in rows]),
                "final": spread([float(rows[s][-1]["score"]) for s in rows]),
                "zero_shot": spread([float(rows[s][0]["score"]) for s in rows]),
            }
        per_kind = {}
        for kind, tasks in kinds.items():
            seed_list = sorted(seeds)
            auc = [float(np.mean([per_task[t]["auc"]["values"][i] for t in tasks])) for i in range(len(seed_list))]
            final = [float(np.mean([per_task[t]["final"]["values"][i] for t in tasks])) for i in range(len(seed_list))]
            zero = [
                float(np.mean([per_task[t]["zero_shot"]["values"][i] for t in tasks])) for i in range(len(seed_list))
            ]
            curve = []
            for b in range(len(per_task[tasks[0]]["budgets"])):
                curve.append(
                    spread(
                        [
                            float(np.mean([per_task[t]["score"][b]["values"][i] for t in tasks]))
                            for i in range(len(seed_list))
                        ]
                    )
                )
            per_kind[kind] = {
                "tasks": tasks,
                "budgets": per_task[tasks[0]]["budgets"],
                "auc": spread(auc),
                "final": spread(final),
                "zero_shot": spread(zero),
                "score": curve,
                "iqm": iqm_with_ci({t: per_task[t]["final"]["values"] for t in tasks}),
            }
        out[agent] = {"per_task": per_task, "per_kind": per_kind}
    return out


def _fmt(s: dict[str, Any]) -> str:
    if s.get("mean") is None:
        return "-"
    return f"{s['mean']:.3f} ± {s['std']:.3f}" if s["seeds"] > 1 else f"{s['mean']:.3f}"


# ---------------------------------------------------------------------------------- writing
def _inputs_digest(jobs: list[Job]) -> str:
    h = hashlib.sha256(f"outputs-v{OUTPUTS_VERSION}".encode())
    for job in sorted(jobs, key=lambda j: j.digest):
        done = Path(job.folder) / DONE
        h.update(job.digest.encode())
        h.update(done.read_bytes() if done.exists() else b"missing")
    return h.hexdigest()[:16]


def write_outputs(
    exp: Experiment,
    jobs: list[Job],
    out: str | os.PathLike,
    log: Callable[[str], None] = print,
    force: bool = False,
) -> dict[str, str]:
    """Write every output of a finished experiment into ``out`` (skipped when its inputs are unchanged)."""
    root = Path(out)
    stamp_path = root / "outputs.json"
    key = _inputs_digest(jobs)
    if not force and stamp_path.exists():
        stamp = json.loads(stamp_path.read_text())
        if stamp.get("inputs") == key and all((root / p).exists() for p in stamp.get("files", {}).values()):
            log(f"outputs: up to date ({root / 'README.md'})")
            return stamp["files"]
    files: dict[str, Path] = {}
    notes: list[str] = []
    # merged reports per agent: the final evaluations of all seeds, run-level statistics
    merged: dict[str, Report] = {}
    finals = final_reports(exp, jobs)
    for agent in exp.agents:
        if agent not in finals:
            notes.append(f"{agent}: its training runs hold no evaluation report (no merged report, no training curve)")
    for agent, reports in finals.items():
        try:
            merged[agent] = Report.merge(reports)
        except ReportError as err:
            notes.append(f"{agent}: its seeds' final reports do not merge: {err}")
            continue
        for name, path in write_report(merged[agent], root / "reports" / agent).items():
            files[f"report_{agent}_{name}"] = path
    # comparisons: the first agent against each other one (same episodes: paired)
    names = list(merged)
    for other in names[1:]:
        try:
            result = compare(merged[names[0]], merged[other])
        except ReportError as err:
            notes.append(f"{names[0]} vs {other}: not compared: {err}")
            continue
        result["x"], result["y"] = names[0], other
        folder = root / "comparisons" / f"{names[0]}-vs-{other}"
        files[f"comparison_{other}"] = atomic_write_text(folder / "comparison.md", comparison_markdown(result))
        atomic_write_text(folder / "comparison.json", json.dumps(result, indent=1))
        files[f"profiles_{other}"] = profile_plot(result, folder / "profiles.png")
    # figures
    curves = training_curves(exp, jobs)
    files.update(training_figures(exp, curves, root / "figures"))
    adapt = adaptation_results(jobs)
    summary = adaptation_summary(exp, adapt) if adapt else {}
    metric = curves["metric"] or "success"
    if summary:
        a_metric = next(iter(next(iter(adapt.values())).values()))
        metric_a = next(iter(a_metric.values())).metric
        files.update(adaptation_figures(exp, summary, metric_a, root / "figures"))
    files["aggregates"] = aggregate_figure(merged, summary, metric, root / "figures")
    # tables
    final = _final_numbers(exp, curves)
    results = {"experiment": exp.name, "metric": metric, "training": final, "adaptation": summary, "notes": notes}
    files["results_json"] = atomic_write_text(root / "results.json", json.dumps(results, indent=1, default=str))
    files["results_md"] = atomic_write_text(root / "results.md", _results_markdown(exp, final, summary, metric, notes))
    rel = {k: os.path.relpath(v, root) for k, v in files.items()}
    files["index"] = atomic_write_text(root / "README.md", _index(exp, jobs, rel, merged, notes))
    rel["index"] = "README.md"
    atomic_write_text(stamp_path, json.dumps({"inputs": key, "files": rel}, indent=1) + "\n")
    log(f"outputs: {len(rel)} files, index {root / 'README.md'}")
    return rel


def _final_numbers(exp: Experiment, curves: dict[str, Any]) -> dict[str, Any]:
    """Per agent and phase: the final evaluation's mean score over tasks, mean and std over seeds, and the
    area under the training curve (the mean score over the evaluated steps, trapezoids)."""
    out: dict[str, Any] = {}
    for agent, by_phase in curves["curves"].items():
        for phase, seeds in by_phase.items():
            finals, aucs = [], []
            for points in seeds.values():
                steps = sorted(points)
                finals.append(points[steps[-1]]["mean"])
                rows = [{"budget": s, "score": points[s]["mean"]} for s in steps]
                aucs.append(AdaptationReport.area_under_curve(rows))
            out.setdefault(agent, {})[phase] = {"final": spread(finals), "auc": spread(aucs)}
    return out


def _results_markdown(exp: Experiment, final: dict, summary: dict, metric: str, notes: list[str]) -> str:
    label = metric_label(metric)
    lines = [
        f"# {exp.name}: results",
        "",
        f"Every number is a mean over seeds ± the standard deviation over seeds ({len(exp.seeds)} seed(s): "
        f"{', '.join(map(str, exp.seeds))}); scores are {label}s. Training: the mean over tasks of the final "
        "evaluation, and the area under the training curve (AUC: the mean score over the evaluated steps, "
        "trapezoids, divided by the step range). Adaptation: the score after the last budget and the AUC over "
        "the budgets (AdaptationReport.area_under_curve), per test kind (mean over its tasks) and per task.",
        "",
        "## Training",
        "",
    ]
    rows = []
    for agent, phases in final.items():
        tr, te = phases.get("train", {}), phases.get("test", {})
        rows.append(
            [
                agent,
                _fmt(tr.get("final", {})),
                _fmt(tr.get("auc", {})),
                _fmt(te.get("final", {})),
                _fmt(te.get("auc", {})),
            ]
        )
    header = ["agent", "train final", "train AUC", "test final (zero-shot)", "test AUC (during training)"]
    lines += [markdown_table(header, rows)]
    if summary:
        budgets = exp.adapt["budgets"] if exp.adapt else []
        lines += ["", f"## Adaptation (budgets {', '.join(map(str, budgets))} env steps)", ""]
        rows = []
        for agent, s in summary.items():
            for kind, row in s["per_kind"].items():
                iqm = row["iqm"]
                rows.append(
                    [
                        agent,
                        kind,
                        len(row["tasks"]),
                        _fmt(row["zero_shot"]),
                        _fmt(row["final"]),
                        _fmt(row["auc"]),
                        f"{iqm['iqm']:.3f} [{iqm['ci'][0]:.3f}, {iqm['ci'][1]:.3f}]",
                    ]
                )
        header = ["agent", "kind", "tasks", "zero-shot", "final", "AUC", "IQM final (95% CI)"]
        lines += [markdown_table(header, rows), "", "Per test task (AUC; final):", ""]
        agents = list(summary)
        rows = []
        for task in exp.tested_tasks:
            cells = [task, exp.split.kind(task)]
            for a in agents:
                r = summary[a]["per_task"][task]
                cells.append(f"{_fmt(r['auc'])}; {_fmt(r['final'])}")
            rows.append(cells)
        lines += [markdown_table(["task", "kind", *agents], rows)]
    if notes:
        lines += ["", "## Notes", "", *(f"- {n}" for n in notes)]
    return "\n".join(lines) + "\n"


def _index(exp: Experiment, jobs: list[Job], files: dict[str, str], merged: dict[str, Report], notes: list[str]) -> str:
    trains = [j for j in jobs if j.kind == "train"]
    adapts = [j for j in jobs if j.kind == "adapt"]
    lines = [
        f"# Experiment `{exp.name}`",
        "",
        exp.description.strip() or "",
        "",
        f"- file: `{exp.source}`; split `{exp.split.name}` (digest `{exp.split.digest}`); "
        f"train tasks: {', '.join(exp.train_tasks or exp.split.train)}; test tasks: {', '.join(exp.tested_tasks)}",
        f"- agents: {', '.join(f'{a.name} ({a.kind} {a.preset}, adapt {a.adapt})' for a in exp.agents.values())}",
        f"- seeds {exp.seeds}; {exp.train['steps']} training env steps; adaptation budgets "
        f"{exp.adapt['budgets'] if exp.adapt else 'none'}",
        f"- jobs: {len(trains)} training and {len(adapts)} adaptation, in `jobs/` (each: job.json, attempt logs, run/)",
        "",
        "## Files",
        "",
        "- [results.md](results.md): final and area-under-curve numbers (mean ± std over seeds); "
        "[results.json](results.json) the same as data",
    ]
    for key, label in (
        ("training", "training curves, mean over tasks, bands over seeds"),
        ("training_per_task", "training curves per train task"),
        ("adaptation", "adaptation curves per test task (recombination vs novel)"),
        ("adaptation_kinds", "adaptation curves per test kind"),
        ("aggregates", "rliable-style IQM and mean with 95% CIs"),
    ):
        if key in files:
            lines.append(f"- [{files[key]}]({files[key]}): {label}")
    for agent in merged:
        md = files.get(f"report_{agent}_markdown")
        if md:
            lines.append(f"- [{md}]({md}): merged report of {agent} (all seeds, final evaluation)")
    for key, path in files.items():
        if key.startswith("comparison_"):
            lines.append(f"- [{path}]({path}): {list(merged)[0]} vs {key.removeprefix('comparison_')}")
    for key in ("training", "adaptation", "aggregates"):
        if key in files:
            lines += ["", f"![{key}]({files[key]})"]
    if notes:
        lines += ["", "## Notes", "", *(f"- {n}" for n in notes)]
    return "\n".join(lines) + "\n"
