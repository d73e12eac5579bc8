"""Aggregate several ``wm3c identify`` runs into one table (mean and spread over seeds), JSON + markdown.

    wm3c summarize RUN_DIR [RUN_DIR ...] --out results.json

Runs are grouped by variant (factorized or not), process draw and configuration: runs that differ in
anything but their seed (and the keys that only say where and how often a run reports) never share
a group, and such a group's name lists the keys where it differs from its variant's other groups
(``factorized, gate_init=1.0``). For each group the block R^2 matrix, its diagonal minimum,
off-diagonal mean and the imagination R^2 (mean over blocks) at steps 1, 5 and the last are
reported as mean +- standard deviation over the runs (population std, ``ddof=0``) with min and max.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from compenv.io import atomic_write_text

#: keys that do not change what a run learns or how it is scored: runs that differ only in these pool
RUN_KEYS = frozenset({"seed", "device", "log_every", "eval_every", "checkpoint_every", "snapshot_every"})


def load_runs(paths: Sequence[str | Path]) -> list[dict[str, Any]]:
    """The ``identification.json`` summary of each run folder (a clear error for a folder without one,
    or of an older layout: ``wm3c migrate`` brings it up to date)."""
    from agents.common import RunDir

    out = []
    for path in paths:
        file = Path(path) / "identification.json"
        if not file.exists():
            raise ValueError(f"{str(path)!r} holds no identification.json (not a finished `wm3c identify` run)")
        RunDir.open(path, agent="wm3c")
        out.append(json.loads(file.read_text()))
    return out


def _config_key(run: dict[str, Any]) -> tuple[tuple[str, str], ...]:
    config = run.get("config", {})
    return tuple(sorted((k, repr(v)) for k, v in config.items() if k not in RUN_KEYS | {"process_seed", "factorized"}))


def _group_names(runs: Sequence[dict[str, Any]]) -> list[str]:
    """Each run's group: variant, process draw (when not 0) and the config keys that set it apart."""
    base = []
    for run in runs:
        name = "factorized" if run["factorized"] else "unfactorized"
        if not run["factorized"] and run.get("config", {}).get("baseline_tokens"):
            name += " with tokens"  # the token-conditioned baseline
        draw = int(run["process_seed"])
        base.append(name if draw == 0 else f"{name}, process {draw}")
    names = []
    for name, run in zip(base, runs, strict=True):
        configs = {_config_key(r) for b, r in zip(base, runs, strict=True) if b == name}
        if len(configs) > 1:  # say where this run's configuration differs from the others of its variant
            mine = dict(_config_key(run))
            keys = sorted({k for c in configs for k, _ in c})
            differ = [k for k in keys if len({dict(c).get(k) for c in configs}) > 1]
            name += "".join(f", {k}={mine.get(k, 'missing')}" for k in differ)
        names.append(name)
    return names


def _stat(values: Sequence[float]) -> dict[str, float]:
    arr = np.asarray(values, dtype=float)
    return {"mean": float(arr.mean()), "std": float(arr.std()), "min": float(arr.min()), "max": float(arr.max())}


def _stat_rows(rows: Sequence[Sequence[float]]) -> dict[str, list[float]]:
    arr = np.asarray(rows, dtype=float)
    return {"mean": arr.mean(0).tolist(), "std": arr.std(0).tolist()}


def summarize(runs: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Per variant, process draw and configuration (see the module's docstring): seeds, matrix mean/std,
    and the scalar statistics. Runs of different process draws or configurations never share a group."""
    groups: dict[str, list[dict[str, Any]]] = {}
    for name, run in zip(_group_names(runs), runs, strict=True):
        groups.setdefault(name, []).append(run)
    out: dict[str, Any] = {}
    for name, group in groups.items():
        features = {r["block_features"] for r in group}
        if len(features) > 1:
            raise ValueError(f"the {name} runs were scored with different block features {sorted(features)}")
        (chosen,) = features
        mats = np.asarray([r["block_r2"] for r in group])
        ima = np.asarray([r["imagination_r2_mean"] for r in group])
        scored_all = all("by_features" in r for r in group)
        kinds = [k for k in group[0].get("by_features", {}) if k != chosen] if scored_all else []
        out[name] = {
            "block_features": chosen,
            "runs": [r["run"] for r in group],
            "seeds": [r["seed"] for r in group],
            "process_seed": int(group[0]["process_seed"]),
            "steps": [r["steps"] for r in group],
            "matrix_mean": mats.mean(0).tolist(),
            "matrix_std": mats.std(0).tolist(),
            "diagonal_min": _stat([r["diagonal_min"] for r in group]),
            "diagonal_mean": _stat([float(np.mean(r["diagonal"])) for r in group]),
            "off_diagonal_mean": _stat([r["off_diagonal_mean"] for r in group]),
            "off_diagonal_max": _stat([r["off_diagonal_max"] for r in group]),
            "imagination_step1": _stat(ima[:, 0]),
            "imagination_step5": _stat(ima[:, min(4, ima.shape[1] - 1)]),
            "imagination_last": _stat(ima[:, -1]),
            "target_met": [bool(r["target_met"]) for r in group],
            "imagination_by_step": _stat_rows(ima),
        }
        refs = [r.get("references") for r in group]
        if all(ref is not None for ref in refs):  # the true process's floors, on each run's episodes
            out[name]["references"] = {
                "true_vs_true_off_diagonal": _stat([ref["true_vs_true"]["off_diagonal_mean"] for ref in refs]),
                "oracle_imagination": _stat_rows([ref["oracle_imagination"] for ref in refs]),
                "action_only_imagination": _stat_rows([ref["action_only_imagination"] for ref in refs]),
            }
        curves = [r.get("curve") for r in group]
        if all(c is not None and c["steps"] == curves[0]["steps"] for c in curves):  # every run scored the same steps
            out[name]["curve"] = {
                "steps": curves[0]["steps"],
                "diagonal_mean": _stat_rows([c["diagonal_mean"] for c in curves]),
                "off_diagonal_mean": _stat_rows([c["off_diagonal_mean"] for c in curves]),
            }
        out[name]["other_features"] = {  # the same runs scored with the other kinds of block features
            kind: {
                "diagonal_min": _stat([min(r["by_features"][kind]["diagonal"]) for r in group]),
                "diagonal": _stat_rows([r["by_features"][kind]["diagonal"] for r in group]),
                "off_diagonal_mean": _stat([r["by_features"][kind]["off_diagonal_mean"] for r in group]),
            }
            for kind in kinds
        }
    return out


def markdown(summary: dict[str, Any]) -> str:
    """The summary as markdown tables."""
    lines = [
        "| variant | block features | seeds | diagonal min | diagonal mean | off-diagonal mean | off-diagonal max | "
        "imagination R^2 step 1 | step 5 | last step | target met |",
        "|---" * 11 + "|",
    ]
    for name, s in summary.items():

        def f(key: str, s: dict[str, Any] = s) -> str:
            return f"{s[key]['mean']:.3f} +- {s[key]['std']:.3f}"

        met = sum(s["target_met"])
        lines.append(
            f"| {name} | {s['block_features']} | {', '.join(map(str, s['seeds']))} | "
            f"{f('diagonal_min')} | {f('diagonal_mean')} | "
            f"{f('off_diagonal_mean')} | {f('off_diagonal_max')} | {f('imagination_step1')} | "
            f"{f('imagination_step5')} | {f('imagination_last')} | {met}/{len(s['target_met'])} |"
        )
    for name, s in summary.items():
        for kind, o in s.get("other_features", {}).items():
            diag = " / ".join(f"{v:.3f}" for v in o["diagonal"]["mean"])
            lines.append(
                f"\nWith {kind} features instead, {name}: diagonal {diag} (min "
                f"{o['diagonal_min']['mean']:.3f} +- {o['diagonal_min']['std']:.3f}), off-diagonal mean "
                f"{o['off_diagonal_mean']['mean']:.3f} +- {o['off_diagonal_mean']['std']:.3f}."
            )
    for name, s in summary.items():
        if "references" in s:
            ref = s["references"]
            oracle, action = ref["oracle_imagination"]["mean"], ref["action_only_imagination"]["mean"]
            lines.append(
                f"\nFloors of the true process ({name}'s episodes): true-vs-true off-diagonal "
                f"{ref['true_vs_true_off_diagonal']['mean']:.3f}; imagination R^2 of the true model from the true "
                f"start {oracle[0]:.3f} at step 1, {oracle[-1]:.3f} at the last; from the mean start (actions "
                f"only) {action[0]:.3f} / {action[-1]:.3f}."
            )
    for name, s in summary.items():
        lines += [
            "",
            f"Block R^2, {name} (mean +- std over seeds; rows estimated, columns true):",
            "",
            "| est \\ true | c1 | c2 | c3 |",
            "|---|---|---|---|",
        ]
        for i, (row, srow) in enumerate(zip(s["matrix_mean"], s["matrix_std"], strict=True)):
            cells = " | ".join(f"{v:.3f} +- {e:.3f}" for v, e in zip(row, srow, strict=True))
            lines.append(f"| c{i + 1} | {cells} |")
    return "\n".join(lines) + "\n"


def written_files(out: str | Path) -> tuple[Path, Path]:
    """What :func:`write` writes for ``out``: the JSON file and the same name with ``.md``."""
    out = Path(out)
    return out, out.with_suffix(".md")


def write(summary: dict[str, Any], out: str | Path) -> None:
    """``out`` (JSON) and the same name with ``.md``."""
    json_path, md_path = written_files(out)
    atomic_write_text(json_path, json.dumps(summary, indent=2) + "\n")
    atomic_write_text(md_path, markdown(summary))


def figure(summary: dict[str, Any], out: str | Path) -> Path:
    """The paper's figure 3 in one PNG: the first factorized group's block R^2 matrix (mean over seeds), the mean
    diagonal R^2 against updates per group (groups whose runs kept snapshots; band: +-1 std over
    seeds), and imagination R^2 on the unseen tasks per step per group (band likewise)."""
    from compenv.io import pyplot, write_png

    if not summary:
        raise ValueError("nothing to draw: the summary has no groups")
    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    first = next((name for name in summary if name.startswith("factorized")), next(iter(summary)))
    mat = np.asarray(summary[first]["matrix_mean"])
    n_seeds = len(summary[first]["seeds"])
    names = [f"c{i + 1}" for i in range(mat.shape[0])]
    axes[0].imshow(mat, vmin=0, vmax=1, cmap="viridis")
    for i in range(mat.shape[0]):
        for j in range(mat.shape[1]):
            axes[0].text(j, i, f"{mat[i, j]:.2f}", ha="center", va="center", color="w" if mat[i, j] < 0.6 else "k")
    axes[0].set(xticks=range(len(names)), yticks=range(len(names)), xticklabels=names, yticklabels=names)
    axes[0].set(
        xlabel="true component",
        ylabel="estimated block",
        title=f"block R^2, {first} ({n_seeds} seed{'' if n_seeds == 1 else 's'})",
    )
    drawn = 0
    for name, s in summary.items():
        if "curve" in s:
            c = s["curve"]
            mean, std = np.asarray(c["diagonal_mean"]["mean"]), np.asarray(c["diagonal_mean"]["std"])
            (line,) = axes[1].plot(c["steps"], mean, label=name)
            axes[1].fill_between(c["steps"], mean - std, mean + std, color=line.get_color(), alpha=0.2)
            drawn += 1
        ima = s["imagination_by_step"]
        mean, std = np.asarray(ima["mean"]), np.asarray(ima["std"])
        steps = np.arange(1, len(mean) + 1)
        (line,) = axes[2].plot(steps, mean, marker="o", ms=3, label=name)
        axes[2].fill_between(steps, mean - std, mean + std, color=line.get_color(), alpha=0.2)
    ref = summary[first].get("references")
    if ref is not None:
        for key, label in (
            ("oracle_imagination", "true model, true start"),
            ("action_only_imagination", "true model, mean start"),
        ):
            mean = np.asarray(ref[key]["mean"])
            axes[2].plot(
                np.arange(1, len(mean) + 1), mean, color="0.4", ls="--" if "oracle" in key else ":", label=label
            )
    axes[1].set(xlabel="world-model updates", ylabel="mean diagonal R^2", title="identification over training")
    if not drawn:
        axes[1].text(
            0.5,
            0.5,
            "no run kept snapshots\n(offline.snapshot_every)",
            ha="center",
            va="center",
            transform=axes[1].transAxes,
        )
    axes[2].set(xlabel="imagination step", ylabel="R^2 (mean over components)", title="imagination on unseen tasks")
    for ax in axes[1:]:
        ax.grid(alpha=0.3)
        if ax.lines:
            ax.legend(fontsize=7)
    fig.tight_layout()
    return write_png(fig, out)
