"""Aggregate several ``wm3c identify`` runs into one table (mean and spread over seeds), JSON + markdown.

    wm3c summarize RUN_DIR [RUN_DIR ...] --out results.json

Runs are grouped by variant (factorized or not); for each group the block R^2 matrix, its diagonal
minimum, off-diagonal mean and the imagination R^2 (mean over blocks) at steps 1, 5 and the last are
reported as mean +- standard deviation over the runs (population std, ``ddof=0``) with min and max.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from compenv.io import atomic_write_text


def load_runs(paths: Sequence[str | Path]) -> list[dict[str, Any]]:
    """The ``identification.json`` summary of each run folder (a clear error for a folder without one)."""
    out = []
    for path in paths:
        file = Path(path) / "identification.json"
        if not file.exists():
            raise ValueError(f"{str(path)!r} holds no identification.json (not a finished `wm3c identify` run)")
        out.append(json.loads(file.read_text()))
    return out


def _stat(values: Sequence[float]) -> dict[str, float]:
    arr = np.asarray(values, dtype=float)
    return {"mean": float(arr.mean()), "std": float(arr.std()), "min": float(arr.min()), "max": float(arr.max())}


def _stat_rows(rows: Sequence[Sequence[float]]) -> dict[str, list[float]]:
    arr = np.asarray(rows, dtype=float)
    return {"mean": arr.mean(0).tolist(), "std": arr.std(0).tolist()}


def summarize(runs: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Per variant (and process draw, when not the default 0): seeds, matrix mean/std, and the scalar
    statistics. Runs of different process draws never share a group."""
    groups: dict[str, list[dict[str, Any]]] = {}
    for run in runs:
        name = "factorized" if run["factorized"] else "unfactorized"
        draw = int(run.get("process_seed", 0))  # runs from before the key trained on draw 0
        groups.setdefault(name if draw == 0 else f"{name}, process {draw}", []).append(run)
    out: dict[str, Any] = {}
    for name, group in groups.items():
        # runs from before the choice of block features scored the probabilities
        features = {r.get("block_features", "probs") for r in group}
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
            "process_seed": int(group[0].get("process_seed", 0)),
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


def write(summary: dict[str, Any], out: str | Path) -> None:
    """``out`` (JSON) and the same name with ``.md``."""
    out = Path(out)
    atomic_write_text(out, json.dumps(summary, indent=2) + "\n")
    atomic_write_text(out.with_suffix(".md"), markdown(summary))
