"""Reports of the evaluation protocol: per task, per token, seen vs unseen, with confidence intervals.

A :class:`Report` holds every episode record and the stamp of what affects results; all summary
numbers are computed from the records, so a report read back from JSON, or merged from several
seeds, gives the same tables. Confidence intervals are 95% percentile bootstraps that resample
episodes within each task (seeds pooled), with a fixed generator so the numbers are reproducible.
"""

from __future__ import annotations

import json
import math
import os
import zlib
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from compenv._io import atomic_write_text

FORMAT = "compenv-report/1"
ADAPTATION_FORMAT = "compenv-adaptation-report/1"
GROUPS = ("train", "recombination", "novel")
N_BOOTSTRAP = 2000


class ReportError(ValueError):
    """A report file that cannot be read, or reports that cannot be merged."""


@dataclass(frozen=True)
class EpisodeRecord:
    """One evaluated episode."""

    task: str
    episode: int
    seed: int
    reset_seed: int
    success: bool
    episode_return: float
    length: int
    first_success_step: int | None


def interquartile_mean(values: Sequence[float]) -> float:
    """Mean of the middle 50% of ``values`` (rliable's IQM; the plain mean below 4 values)."""
    x = np.sort(np.asarray(values, dtype=float))
    if x.size < 4:
        return float(x.mean()) if x.size else math.nan
    cut = int(math.floor(0.25 * x.size))
    return float(x[cut : x.size - cut].mean())


def _ci(samples: np.ndarray) -> tuple[float, float]:
    samples = samples[np.isfinite(samples)]
    if samples.size == 0:
        return (math.nan, math.nan)
    lo, hi = np.percentile(samples, [2.5, 97.5])
    return (float(lo), float(hi))


def _bootstrap_task_rates(successes: dict[str, np.ndarray], salt: int) -> dict[str, np.ndarray]:
    """Bootstrap distribution of each task's success rate: ``N_BOOTSTRAP`` resamples of its episodes.

    Each task's resampling has its own generator, seeded by ``salt`` and the task's name, so a
    task's CI depends on its own episodes only (not on which other tasks the report holds, nor on
    the order reports were merged in); ``successes`` must be in (seed, episode) order.
    """
    out = {}
    for task, s in successes.items():
        rng = np.random.default_rng([salt, zlib.crc32(task.encode())])
        idx = rng.integers(0, s.size, size=(N_BOOTSTRAP, s.size))
        out[task] = s[idx].mean(axis=1)
    return out


def _jsonable(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def _num(value: Any) -> float:
    return math.nan if value is None else float(value)


#: Stamp entries that may differ between reports merged into one; the merged stamp lists them.
MERGE_RECORDED = ("versions", "render", "episodes_per_task", "vectorization_mode", "num_envs")


@dataclass
class Report:
    """Episodes of one agent on a split (one or both phases, one or more seeds) and their summary.

    ``split`` holds the split's ``name``, ``digest``, ``kinds`` (task -> train / recombination /
    novel) and ``tokens`` (task -> component -> token) of the evaluated tasks.
    """

    split: dict[str, Any]
    episodes: list[EpisodeRecord]
    stamp: dict[str, Any] = field(default_factory=dict)

    # ------------------------------------------------------------------------ grouping
    @property
    def tasks(self) -> list[str]:
        """Evaluated tasks, in the order they were first recorded."""
        return list(dict.fromkeys(e.task for e in self.episodes))

    @property
    def seeds(self) -> list[int]:
        return sorted({e.seed for e in self.episodes})

    def kind(self, task: str) -> str:
        return self.split["kinds"][task]

    def _successes(self) -> dict[str, np.ndarray]:
        """Each task's successes in (seed, episode) order, whatever order the records are in."""
        out: dict[str, list[float]] = {}
        for e in sorted(self.episodes, key=lambda e: (e.seed, e.episode)):
            out.setdefault(e.task, []).append(float(e.success))
        return {t: np.asarray(v) for t, v in out.items()}

    # ------------------------------------------------------------------------ summaries
    def per_task(self) -> dict[str, dict[str, Any]]:
        """Success rate with its 95% CI, mean return, episodes and kind, for each task."""
        successes = self._successes()
        boot = _bootstrap_task_rates(successes, salt=0)
        out = {}
        for task in self.tasks:
            eps = [e for e in self.episodes if e.task == task]
            steps = [e.first_success_step for e in eps if e.first_success_step is not None]
            out[task] = {
                "kind": self.kind(task),
                "success": float(successes[task].mean()),
                "ci": _ci(boot[task]),
                "mean_return": float(np.mean([e.episode_return for e in eps])),
                "episodes": len(eps),
                "mean_steps_to_success": float(np.mean(steps)) if steps else None,
            }
        return out

    def per_token(self) -> dict[str, dict[str, dict[str, Any]]]:
        """For each component and token: success on the train tasks and on the test tasks with it."""
        per_task = self.per_task()
        out: dict[str, dict[str, dict[str, Any]]] = {}
        for task, tokens in self.split["tokens"].items():
            if task not in per_task:
                continue
            side = "train" if per_task[task]["kind"] == "train" else "test"
            for comp, tok in tokens.items():
                cell = out.setdefault(comp, {}).setdefault(tok, {"train": [], "test": []})
                cell[side].append(per_task[task]["success"])
        return {
            comp: {
                tok: {
                    "train_success": float(np.mean(c["train"])) if c["train"] else None,
                    "test_success": float(np.mean(c["test"])) if c["test"] else None,
                    "train_tasks": len(c["train"]),
                    "test_tasks": len(c["test"]),
                }
                for tok, c in sorted(toks.items())
            }
            for comp, toks in out.items()
        }

    def aggregates(self) -> dict[str, Any]:
        """Mean and IQM success over the tasks of each group, with CIs, and the compositional gap.

        The gap is mean test success (recombination and novel tasks) over mean train success.
        """
        successes = self._successes()
        boot = _bootstrap_task_rates(successes, salt=1)
        groups: dict[str, list[str]] = {g: [t for t in self.tasks if self.kind(t) == g] for g in GROUPS}
        groups["test"] = groups["recombination"] + groups["novel"]
        out: dict[str, Any] = {}
        means_boot: dict[str, np.ndarray] = {}
        for g, tasks in groups.items():
            if not tasks:
                continue
            rates = [float(successes[t].mean()) for t in tasks]
            stacked = np.stack([boot[t] for t in tasks])  # (tasks, N_BOOTSTRAP)
            means_boot[g] = stacked.mean(axis=0)
            iqm_boot = np.array([interquartile_mean(stacked[:, b]) for b in range(N_BOOTSTRAP)])
            out[g] = {
                "tasks": len(tasks),
                "mean": float(np.mean(rates)),
                "mean_ci": _ci(means_boot[g]),
                "iqm": interquartile_mean(rates),
                "iqm_ci": _ci(iqm_boot),
            }
        if "train" in out and "test" in out:
            train_mean = out["train"]["mean"]
            with np.errstate(divide="ignore", invalid="ignore"):
                ratio_boot = np.where(means_boot["train"] > 0, means_boot["test"] / means_boot["train"], np.nan)
            out["gap"] = {
                "test_over_train": out["test"]["mean"] / train_mean if train_mean > 0 else None,
                "ci": _ci(ratio_boot),
                # resamples whose train success is 0 have no ratio: the CI is over the others
                "ci_undefined_fraction": float(np.mean(~np.isfinite(ratio_boot))),
            }
        return out

    # ------------------------------------------------------------------------ I/O
    def to_dict(self) -> dict[str, Any]:
        return _jsonable(
            {
                "format": FORMAT,
                "stamp": self.stamp,
                "split": self.split,
                "summary": {
                    "aggregates": self.aggregates(),
                    "per_task": self.per_task(),
                    "per_token": self.per_token(),
                },
                "episodes": [asdict(e) for e in self.episodes],
            }
        )

    def to_json(self, path: str | os.PathLike) -> Path:
        """Write the report (records, summary and stamp) atomically."""
        return atomic_write_text(path, json.dumps(self.to_dict(), indent=1))

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "<report>") -> Report:
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            found = data.get("format") if isinstance(data, dict) else type(data).__name__
            raise ReportError(f"{source}: not a compenv report (format {found!r}, expected {FORMAT!r})")
        try:
            episodes = [EpisodeRecord(**e) for e in data["episodes"]]
            return cls(split=data["split"], episodes=episodes, stamp=data.get("stamp", {}))
        except (KeyError, TypeError) as err:
            raise ReportError(f"{source}: malformed report ({err})") from err

    @classmethod
    def from_json(cls, path: str | os.PathLike) -> Report:
        """Read a report written by :meth:`to_json`."""
        try:
            data = json.loads(Path(path).read_text())
        except FileNotFoundError:
            raise FileNotFoundError(f"report file {os.fspath(path)!r} does not exist") from None
        except json.JSONDecodeError as err:
            raise ReportError(f"{path}: not valid JSON ({err})") from None
        return cls.from_dict(data, source=os.fspath(path))

    @classmethod
    def merge(cls, reports: Iterable[Report]) -> Report:
        """One report from several (seeds, or the train and test phases) of the same split and agent.

        Refuses reports of different split digests, agents or environment settings, or that hold
        the same episode twice. Package versions, renderer and run settings may differ: the merged
        stamp keeps the first report's and lists every distinct value under ``stamp["mixed"]``, and
        :meth:`table` says so.
        """
        reports = list(reports)
        if not reports:
            raise ReportError("nothing to merge")
        first = reports[0]
        for r in reports[1:]:
            if r.split["digest"] != first.split["digest"]:
                raise ReportError(
                    f"cannot merge reports of different splits: {first.split['name']!r} (digest "
                    f"{first.split['digest']}) from {first.stamp.get('source', '?')} and {r.split['name']!r} "
                    f"(digest {r.split['digest']}) from {r.stamp.get('source', '?')}"
                )
            if r.stamp.get("agent") != first.stamp.get("agent"):
                raise ReportError(
                    "cannot merge reports of different agents: "
                    f"{first.stamp.get('agent')!r} and {r.stamp.get('agent')!r}"
                )
            if r.stamp.get("env_kwargs") != first.stamp.get("env_kwargs"):
                raise ReportError(
                    f"cannot merge reports with different environment settings: {first.stamp.get('env_kwargs')} "
                    f"vs {r.stamp.get('env_kwargs')}"
                )
        seen: set[tuple[str, int, int]] = set()
        episodes: list[EpisodeRecord] = []
        for r in reports:
            for e in r.episodes:
                key = (e.task, e.seed, e.episode)
                if key in seen:
                    raise ReportError(f"episode {e.episode} of task {e.task!r} with seed {e.seed} appears twice")
                seen.add(key)
                episodes.append(e)
        split = dict(first.split)
        split["kinds"] = {k: v for r in reports for k, v in r.split["kinds"].items()}
        split["tokens"] = {k: v for r in reports for k, v in r.split["tokens"].items()}
        stamp = dict(first.stamp)
        stamp["phases"] = sorted({p for r in reports for p in r.stamp.get("phases", [])})
        stamp["seeds"] = sorted({s for r in reports for s in r.stamp.get("seeds", [])})
        stamp["merged_from"] = [r.stamp.get("source") for r in reports]
        # conditions that may differ between mergeable reports: kept, and listed when they do
        mixed = {}
        for key in MERGE_RECORDED:
            values = []
            for r in reports:
                if key in r.stamp and r.stamp[key] not in values:
                    values.append(r.stamp[key])
            if len(values) > 1:
                mixed[key] = values
        if mixed:
            stamp["mixed"] = mixed
        return cls(split=split, episodes=episodes, stamp=stamp)

    # ------------------------------------------------------------------------ text
    def table(self) -> str:
        """Per-task and aggregate results as a plain-text table."""
        lines = [f"{'task':24s} {'kind':14s} {'success':>8s} {'95% CI':>14s} {'return':>9s} {'episodes':>8s}"]
        if self.stamp.get("mixed"):
            listed = "; ".join(f"{k}: {v}" for k, v in self.stamp["mixed"].items())
            lines.insert(0, f"note: merged from reports that differ in {listed}")
        for task, row in self.per_task().items():
            lo, hi = row["ci"]
            lines.append(
                f"{task:24s} {row['kind']:14s} {row['success']:8.2f} {f'[{lo:.2f}, {hi:.2f}]':>14s} "
                f"{row['mean_return']:9.1f} {row['episodes']:8d}"
            )
        agg = self.aggregates()
        lines.append("")
        for g in (*GROUPS, "test"):
            if g in agg:
                a = agg[g]
                lines.append(
                    f"{g:14s} mean {a['mean']:.2f} [{a['mean_ci'][0]:.2f}, {a['mean_ci'][1]:.2f}]  "
                    f"IQM {a['iqm']:.2f} [{a['iqm_ci'][0]:.2f}, {a['iqm_ci'][1]:.2f}]  ({a['tasks']} tasks)"
                )
        if "gap" in agg:
            gap, (lo, hi) = agg["gap"]["test_over_train"], agg["gap"]["ci"]
            gap_text = "undefined (train success 0)" if gap is None else f"{gap:.2f} [{lo:.2f}, {hi:.2f}]"
            lines.append(f"compositional gap (test / train success): {gap_text}")
        return "\n".join(lines)


@dataclass
class AdaptationReport:
    """Success after each adaptation budget, for each test task of a split.

    ``curves[task]`` is a list of ``{"budget", "success", "ci", "mean_return", "episodes"}`` rows;
    ``adapted`` is False when the agent has no ``adapt``, and then only budget 0 is evaluated.
    """

    split: dict[str, Any]
    budgets: list[int]
    curves: dict[str, list[dict[str, Any]]]
    adapted: bool
    stamp: dict[str, Any] = field(default_factory=dict)

    def kind(self, task: str) -> str:
        return self.split["kinds"][task]

    @staticmethod
    def area_under_curve(rows: Sequence[dict[str, Any]]) -> float:
        """Trapezoid area under success vs budget, divided by the largest budget (so in [0, 1]).

        A single point (zero-shot only) gives its success.
        """
        budgets = np.array([r["budget"] for r in rows], dtype=float)
        success = np.array([r["success"] for r in rows], dtype=float)
        if budgets.size == 1 or budgets[-1] == budgets[0]:
            return float(success.mean())
        area = np.sum((budgets[1:] - budgets[:-1]) * (success[1:] + success[:-1]) / 2.0)
        return float(area / (budgets[-1] - budgets[0]))

    def per_kind(self) -> dict[str, list[dict[str, Any]]]:
        """Mean success over the test tasks of each kind, at each budget."""
        out: dict[str, list[dict[str, Any]]] = {}
        for kind in ("recombination", "novel"):
            tasks = [t for t in self.curves if self.kind(t) == kind]
            if not tasks:
                continue
            rows = []
            for i, budget in enumerate(self.evaluated_budgets):
                rows.append(
                    {"budget": budget, "success": float(np.mean([self.curves[t][i]["success"] for t in tasks]))}
                )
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
        return _jsonable(
            {
                "format": ADAPTATION_FORMAT,
                "stamp": self.stamp,
                "split": self.split,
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
        curves = {t: [dict(r, ci=tuple(_num(c) for c in r["ci"])) for r in rows] for t, rows in data["curves"].items()}
        return cls(data["split"], data["budgets"], curves, data["adapted"], data.get("stamp", {}))

    def table(self) -> str:
        budgets = self.evaluated_budgets
        head = f"{'task':24s} {'kind':14s} " + " ".join(f"{b:>9d}" for b in budgets) + f" {'AUC':>6s}"
        lines = [head]
        auc = self.auc()
        for task, rows in self.curves.items():
            lines.append(
                f"{task:24s} {self.kind(task):14s} "
                + " ".join(f"{r['success']:9.2f}" for r in rows)
                + f" {auc[task]:6.2f}"
            )
        if not self.adapted:
            lines.append("(the agent has no adapt(): zero-shot evaluation only)")
        return "\n".join(lines)
