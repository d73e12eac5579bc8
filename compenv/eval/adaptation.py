"""The adaptation protocol: :func:`evaluate_adaptation` adapts an agent to each test task in budgets and
evaluates it after each; its :class:`AdaptationReport` holds each task's score per budget and the area
under the curve.

:func:`evaluate_adaptation` writes one; a point of a curve is one task's episodes after a
budget (:func:`curve_point`), scored by success (CompMW) or by mean return (CompSynth).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from compenv._checks import bool_value, int_at_least
from compenv.eval.adapters import as_agent
from compenv.eval.agent_api import can_adapt, copy_of, describe, is_privileged
from compenv.eval.evaluation import check_env_kwargs, phase_tasks, run_episodes, split_info
from compenv.eval.identity import agent_fingerprint
from compenv.eval.loop import episode_seed
from compenv.eval.report import EpisodeRecord, ReportError, jsonable
from compenv.eval.stamp import family_env_kwargs, make_stamp, resolved_env_kwargs
from compenv.eval.stats import bootstrap_means, percentile_ci, wilson_interval
from compenv.io import atomic_write_text
from compenv.registration import make
from compenv.tasks.splits import Split, load_split

ADAPTATION_FORMAT = "compenv-adaptation-report/1"


def curve_point(budget: int, records: Sequence[EpisodeRecord]) -> dict[str, Any]:
    """One point of an adaptation curve: one task's episodes after ``budget`` adaptation steps.

    ``score`` is the success rate, or the mean return where success is not applicable (then
    ``success`` is ``None``); ``ci`` is the score's 95% CI (Wilson's for success, else a bootstrap).
    """
    task = records[0].task
    with_success = records[0].success is not None
    scores = np.array([float(r.success) if with_success else r.episode_return for r in records])
    if with_success:
        ci = wilson_interval(int(scores.sum()), scores.size)
    else:
        ci = percentile_ci(bootstrap_means({task: scores}, salt=0)[task])
    return {
        "budget": int(budget),
        "score": float(scores.mean()),
        "success": float(scores.mean()) if with_success else None,
        "ci": ci,
        "mean_return": float(np.mean([r.episode_return for r in records])),
        "episodes": len(records),
    }


def _interval(ci: Any) -> tuple[float, float]:
    """A CI read back from JSON (where NaN is written as ``null``)."""
    return tuple(math.nan if c is None else float(c) for c in ci)


def _row_score(row: dict[str, Any]) -> float:
    return float(row["score"] if "score" in row else row["success"])  # files from before "score" have success


@dataclass
class AdaptationReport:
    """Success (or, on CompSynth, mean return) after each adaptation budget, for each test task of a split.

    ``curves[task]`` is a list of ``{"budget", "score", "success", "ci", "mean_return", "episodes"}``
    rows (:func:`curve_point`); ``adapted`` is False when the agent has no ``adapt``, and then only
    budget 0 is evaluated.
    """

    split: dict[str, Any]
    budgets: list[int]
    curves: dict[str, list[dict[str, Any]]]
    adapted: bool
    stamp: dict[str, Any] = field(default_factory=dict)

    def kind(self, task: str) -> str:
        return self.split["kinds"][task]

    @property
    def metric(self) -> str:
        """``"success"``, or ``"return"`` where the tasks report no success (CompSynth)."""
        rows = [r for rows in self.curves.values() for r in rows]
        return "return" if rows and all(r.get("success") is None for r in rows) else "success"

    @staticmethod
    def area_under_curve(rows: Sequence[dict[str, Any]]) -> float:
        """Trapezoid area under score vs budget, divided by the budget range (so the mean score over it:
        in [0, 1] for success).

        A single point (zero-shot only) gives its score.
        """
        budgets = np.array([r["budget"] for r in rows], dtype=float)
        success = np.array([_row_score(r) for r in rows], dtype=float)
        if budgets.size == 1 or budgets[-1] == budgets[0]:
            return float(success.mean())
        area = np.sum((budgets[1:] - budgets[:-1]) * (success[1:] + success[:-1]) / 2.0)
        return float(area / (budgets[-1] - budgets[0]))

    def per_kind(self) -> dict[str, list[dict[str, Any]]]:
        """Mean score (success, or return) over the test tasks of each kind, at each budget."""
        out: dict[str, list[dict[str, Any]]] = {}
        for kind in ("recombination", "novel"):
            tasks = [t for t in self.curves if self.kind(t) == kind]
            if not tasks:
                continue
            rows = []
            for i, budget in enumerate(self.evaluated_budgets):
                score = float(np.mean([_row_score(self.curves[t][i]) for t in tasks]))
                rows.append({"budget": budget, "score": score, "success": score if self.metric == "success" else None})
            out[kind] = rows
        return out

    @property
    def evaluated_budgets(self) -> list[int]:
        return [r["budget"] for r in next(iter(self.curves.values()))] if self.curves else []

    def auc(self) -> dict[str, float]:
        """Area under the curve of each task and of each kind."""
        out = {t: self.area_under_curve(rows) for t, rows in self.curves.items()}
        out.update({f"kind:{k}": self.area_under_curve(rows) for k, rows in self.per_kind().items()})
        return out

    def to_dict(self) -> dict[str, Any]:
        return jsonable(
            {
                "format": ADAPTATION_FORMAT,
                "stamp": self.stamp,
                "split": self.split,
                "metric": self.metric,
                "budgets": self.budgets,
                "adapted": self.adapted,
                "curves": self.curves,
                "per_kind": self.per_kind(),
                "auc": self.auc(),
            }
        )

    def to_json(self, path: str | os.PathLike) -> Path:
        return atomic_write_text(path, json.dumps(self.to_dict(), indent=1))

    @classmethod
    def from_json(cls, path: str | os.PathLike) -> AdaptationReport:
        data = json.loads(Path(path).read_text())
        if data.get("format") != ADAPTATION_FORMAT:
            raise ReportError(f"{path}: not a compenv adaptation report (format {data.get('format')!r})")
        curves = {t: [dict(r, ci=_interval(r["ci"])) for r in rows] for t, rows in data["curves"].items()}
        return cls(data["split"], data["budgets"], curves, data["adapted"], data.get("stamp", {}))

    def table(self) -> str:
        budgets = self.evaluated_budgets
        head = f"{'task':24s} {'kind':14s} " + " ".join(f"{b:>9d}" for b in budgets) + f" {'AUC':>6s}"
        lines = [head]
        auc = self.auc()
        for task, rows in self.curves.items():
            lines.append(
                f"{task:24s} {self.kind(task):14s} "
                + " ".join(f"{_row_score(r):9.2f}" for r in rows)
                + f" {auc[task]:6.2f}"
            )
        if not self.adapted:
            lines.append("(the agent has no adapt(): zero-shot evaluation only)")
        if self.metric == "return":
            lines.append("(scored by return: these tasks report no success; mean episode return after each budget)")
        else:
            lines.append("(success rate after each budget)")
        return "\n".join(lines)


def evaluate_adaptation(
    agent: Any,
    split: str | os.PathLike | Split = "wm3c",
    budgets: Sequence[int] = (0, 10_000, 50_000, 250_000),
    episodes: int = 10,
    seed: int = 0,
    *,
    tasks: Sequence[str] | None = None,
    progress: bool = True,
    agent_args: dict[str, Any] | None = None,
    name: str | None = None,
    **env_kwargs: Any,
) -> AdaptationReport:
    """For each test task: zero-shot evaluation, then ``agent.adapt(task, env, steps)`` in increments
    up to each budget (on a fresh env of that task only), evaluating after each.

    Every test task starts from a copy of the agent as given, so no test task's data reaches
    another, and each evaluation runs on a copy of the adapted agent, so evaluation episodes never
    reach its adaptation. The env handed to ``adapt`` has been reset with a seed derived from the
    split, task, budget and ``seed`` (never one of the evaluation episodes' seeds). Agents without
    ``adapt`` are evaluated zero-shot only, and the report says so. Curves are of success (CompMW)
    or of mean return (CompSynth), as :func:`~compenv.eval.stamp.scored_by` says. ``agent_args`` and
    ``name`` are :func:`~compenv.eval.evaluation.evaluate`'s: the stamp names the agent and its fingerprint.
    """
    if name is not None and (not isinstance(name, str) or not name.strip()):
        raise ValueError(f"name must be a non-empty string, got {name!r}")
    budgets = [int(b) for b in budgets]
    if any(b < 0 for b in budgets) or budgets != sorted(set(budgets)):
        raise ValueError(f"budgets must be increasing non-negative step counts, got {list(budgets)}")
    if not budgets or budgets[0] != 0:
        budgets = [0, *budgets]
    episodes = int_at_least("episodes", episodes, 1)
    seed = int_at_least("seed", seed, 0)
    sp = load_split(split)
    specs = phase_tasks(sp, "test", tasks)
    resolved = resolved_env_kwargs(env_kwargs, sp.family)
    base = as_agent(agent, seed=seed, env_kwargs=resolved, agent_args=agent_args)
    privileged = is_privileged(base) or bool_value("privileged", env_kwargs.pop("privileged", False))
    adapt_env_kwargs = family_env_kwargs(sp.family, env_kwargs, privileged)
    check_env_kwargs(specs[0], adapt_env_kwargs, base, resolved)
    adapted = can_adapt(base)
    plan = budgets if adapted else [0]
    bar = tqdm(total=len(specs) * len(plan) * episodes, desc="adaptation", unit="ep", disable=not progress)
    curves: dict[str, list[dict[str, Any]]] = {}
    try:
        for spec in specs:
            learner = copy_of(base)
            done_steps, rows = 0, []
            for budget in plan:
                if budget > done_steps:
                    env = make(spec.name, **adapt_env_kwargs)
                    # seeded, and apart from every evaluation episode's seed: reproducible curves
                    env.reset(seed=episode_seed(sp.digest, f"adapt|{spec.name}", budget, seed))
                    try:
                        learner.adapt(spec, env, budget - done_steps)
                    finally:
                        env.close()
                    done_steps = budget
                records = run_episodes(
                    learner, [spec], episodes, seed, sp.digest, progress=bar, privileged=privileged, **env_kwargs
                )
                rows.append(curve_point(budget, records))
            curves[spec.name] = rows
    finally:
        bar.close()
    stamp = make_stamp(
        sp,
        resolved,
        base,
        privileged,
        phases=["test"],
        seeds=[seed],
        episodes_per_task=episodes,
        agent_name=name.strip() if name is not None else describe(base),
        agent_fingerprint=agent_fingerprint(agent, base, agent_args),
    )
    return AdaptationReport(split_info(sp, specs), budgets, curves, adapted, stamp)
