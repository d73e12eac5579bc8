"""Reports of the evaluation protocol: per task, per token, seen vs unseen, with confidence intervals.

A :class:`Report` holds every episode record and the stamp of what affects results; all summary
numbers are computed from the records, so a report read back from JSON, or merged from several
seeds or training runs, gives the same tables.

Statistics follow rliable (Agarwal et al., 2021). Each record names its training ``run`` apart from
its evaluation ``seed``, so several runs evaluated on the same episodes merge, paired. A task's
score is the mean over runs of each run's mean over its episodes. Confidence intervals are 95%:
per task, Wilson's score interval for a success rate of one run, else a percentile bootstrap;
every bootstrap is stratified, resampling runs with replacement within each task (when there are
several) and then episodes within each run, with fixed generators so the numbers are reproducible.
The IQM is rliable's: the 25% trimmed mean of the runs x tasks matrix of scores.

What a report scores (:attr:`Report.metric`): ``"success"`` on CompMW; ``"return"`` on CompSynth,
whose tasks have no goal (its records' success is ``None``: not applicable); ``"normalized"`` once
:meth:`Report.normalized` has put each task's return (or success) on the scale of two reference
agents' (0: random, 1: the planner).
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

from compenv.io import atomic_write_text

FORMAT = "compenv-report/1"
ADAPTATION_FORMAT = "compenv-adaptation-report/1"
GROUPS = ("train", "recombination", "novel")
#: The test kinds the compositional gap is given for ("test": recombination and novel together).
GAP_KINDS = ("recombination", "novel", "test")
N_BOOTSTRAP = 2000
#: The normal quantile of a two-sided 95% interval (Wilson's interval).
Z95 = 1.959963984540054
METRICS = ("success", "return", "normalized")
#: What each metric's per-task value is called in tables and in :meth:`Report.per_token`'s keys.
METRIC_LABELS = {"success": "success", "return": "return", "normalized": "score"}
#: How each per-task CI was computed (``per_task()[task]["ci_method"]``).
CI_METHODS = {
    "wilson": "Wilson score interval of the success rate (one run)",
    "bootstrap": "percentile bootstrap over episodes (one run)",
    "bootstrap-runs": "stratified percentile bootstrap over runs, then episodes within each run",
}
#: One line per metric, printed under each table: what the numbers are.
METRIC_NOTES = {
    "success": "score: success rate per task (an episode succeeds if success occurs at any step), 95% CIs",
    "return": "scored by return: these tasks report no success (not applicable); score: mean episode return "
    "per task, 95% CIs",
    "normalized": "normalized score per task: (mean return - random's) / (planner's - random's) on the same "
    "tasks (0: random, 1: the planner), 95% CIs over this agent's episodes, the references held fixed",
}


class ReportError(ValueError):
    """A report file that cannot be read, or reports that cannot be merged."""


@dataclass(frozen=True)
class EpisodeRecord:
    """One evaluated episode."""

    task: str
    episode: int
    seed: int
    reset_seed: int
    #: whether the task was solved at some step; ``None`` where the env reports no success (CompSynth)
    success: bool | None
    episode_return: float
    length: int
    first_success_step: int | None
    #: the training run the agent came from (``None``: one run, unnamed); apart from ``seed``, which
    #: fixes the episodes, so that several runs can be evaluated on the same episodes and merged
    run: str | None = None


def interquartile_mean(values: Any, axis: int | None = None) -> Any:
    """rliable's IQM: the 25% trimmed mean (``scipy.stats.trim_mean``) of ``values`` flattened, or along ``axis``.

    Pass the runs x tasks matrix of scores (rliable's ``aggregate_iqm``); below 4 values it is the mean.
    """
    from scipy.stats import trim_mean

    x = np.asarray(values, dtype=float)
    if x.size == 0:
        return math.nan
    out = trim_mean(x, 0.25, axis=axis)
    return float(out) if axis is None else out


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson's score interval of a success rate: covers well at small ``n``, and is never a point at 0/n or n/n."""
    if n <= 0:
        return (math.nan, math.nan)
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    lo = 0.0 if successes == 0 else max(0.0, centre - half)
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return (lo, hi)


def percentile_ci(samples: np.ndarray) -> tuple[float, float]:
    """The 95% percentile interval of bootstrap ``samples`` (non-finite ones left out; NaNs if none is left)."""
    samples = samples[np.isfinite(samples)]
    if samples.size == 0:
        return (math.nan, math.nan)
    lo, hi = np.percentile(samples, [2.5, 97.5])
    return (float(lo), float(hi))


_ci = percentile_ci


def _bootstrap_task_rates(scores: dict[str, np.ndarray], salt: int) -> dict[str, np.ndarray]:
    """Bootstrap distribution of each task's mean score over the episodes of one run: ``N_BOOTSTRAP`` resamples."""
    return {t: cells[:, 0] for t, cells in stratified_bootstrap({t: {"": s} for t, s in scores.items()}, salt).items()}


def stratified_bootstrap(cells: dict[str, dict[str, np.ndarray]], salt: int) -> dict[str, np.ndarray]:
    """Bootstrap of each task's per-run mean scores: ``{task: (N_BOOTSTRAP, runs)}``.

    ``cells[task][run]`` are the run's episode scores on the task, in (seed, episode) order. Each
    resample draws the task's runs with replacement (rliable's stratified bootstrap: strata are
    tasks), then each drawn run's episodes with replacement; a task of one run resamples its
    episodes only. Each task has its own generator, seeded by ``salt`` and the task's name, so a
    task's resamples depend on its own episodes only (not on the other tasks of the report, nor on
    the order reports were merged in).
    """
    out = {}
    for task, runs in cells.items():
        rng = np.random.default_rng([salt, zlib.crc32(task.encode())])
        arrays = list(runs.values())
        if len(arrays) == 1:
            s = arrays[0]
            out[task] = s[rng.integers(0, s.size, size=(N_BOOTSTRAP, s.size))].mean(axis=1)[:, None]
            continue
        picks = rng.integers(0, len(arrays), size=(N_BOOTSTRAP, len(arrays)))
        boot = np.empty(picks.shape)
        for r, s in enumerate(arrays):
            chosen = picks == r
            boot[chosen] = s[rng.integers(0, s.size, size=(int(chosen.sum()), s.size))].mean(axis=1)
        out[task] = boot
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
MERGE_RECORDED = (
    "versions",
    "render",
    "episodes_per_task",
    "vectorization_mode",
    "stepping",
    "num_envs",
    "batched_acting",
)


@dataclass
class Report:
    """Episodes of one agent on a split (one or both phases, one or more seeds) and their summary.

    ``split`` holds the split's ``name``, ``digest``, ``kinds`` (task -> train / recombination /
    novel) and ``tokens`` (task -> component -> token) of the evaluated tasks. ``references`` is
    set by :meth:`normalized`: the reference agents' per-task means that scores are normalized by.
    """

    split: dict[str, Any]
    episodes: list[EpisodeRecord]
    stamp: dict[str, Any] = field(default_factory=dict)
    references: dict[str, Any] | None = None

    # ------------------------------------------------------------------------ grouping
    @property
    def tasks(self) -> list[str]:
        """Evaluated tasks, in the order they were first recorded."""
        return list(dict.fromkeys(e.task for e in self.episodes))

    @property
    def seeds(self) -> list[int]:
        """The evaluation seeds (which fix the episodes)."""
        return sorted({e.seed for e in self.episodes})

    @property
    def runs(self) -> list[str | None]:
        """The training runs the episodes came from (``[None]``: one unnamed run)."""
        return sorted({e.run for e in self.episodes}, key=lambda r: (r is not None, r or ""))

    def kind(self, task: str) -> str:
        return self.split["kinds"][task]

    @property
    def raw_metric(self) -> str:
        """What the records score: ``"success"``, or ``"return"`` when none records a success (CompSynth)."""
        applicable = {e.success is not None for e in self.episodes}
        if applicable == {True, False}:
            raise ReportError("the report mixes episodes scored by success with episodes that have none")
        return "return" if applicable == {False} else "success"

    @property
    def metric(self) -> str:
        """What the summaries score: ``"success"``, ``"return"``, or ``"normalized"`` (see :meth:`normalized`)."""
        return "normalized" if self.references else self.raw_metric

    @property
    def metric_label(self) -> str:
        return METRIC_LABELS[self.metric]

    def _raw(self, e: EpisodeRecord) -> float:
        return float(e.success) if self.raw_metric == "success" else float(e.episode_return)

    def episode_score(self, e: EpisodeRecord) -> float:
        """One episode's score under :attr:`metric`: its success (0/1), return, or normalized return."""
        value = self._raw(e)
        if self.references:
            low, high = self.references["random"]["per_task"][e.task], self.references["planner"]["per_task"][e.task]
            value = (value - low) / (high - low)
        return value

    def cells(self) -> dict[str, dict[str, np.ndarray]]:
        """``{task: {run: episode scores}}``, runs in sorted order, episodes in (seed, episode) order."""
        out: dict[str, dict[str, list[float]]] = {}
        for e in sorted(self.episodes, key=lambda e: (e.run or "", e.seed, e.episode)):
            out.setdefault(e.task, {}).setdefault(e.run or "", []).append(self._raw(e))
        cells = {t: {r: np.asarray(v) for r, v in runs.items()} for t, runs in out.items()}
        if self.references:
            low, high = self.references["random"]["per_task"], self.references["planner"]["per_task"]
            cells = {t: {r: (v - low[t]) / (high[t] - low[t]) for r, v in runs.items()} for t, runs in cells.items()}
        return cells

    def _scores(self) -> dict[str, np.ndarray]:
        """Each task's score: the mean over runs of each run's mean (``{task: scalar array}``)."""
        return {t: np.asarray(np.mean([v.mean() for v in runs.values()])) for t, runs in self.cells().items()}

    def score_matrix(self, tasks: Sequence[str] | None = None) -> dict[str, np.ndarray]:
        """Each run's mean score on each task, ``{task: (runs,)}`` (rliable's runs x tasks matrix, by task)."""
        cells = self.cells()
        return {t: np.array([v.mean() for v in cells[t].values()]) for t in (tasks or self.tasks)}

    # ------------------------------------------------------------------------ summaries
    def per_task(self) -> dict[str, dict[str, Any]]:
        """For each task: kind, ``score`` (the :attr:`metric`'s value) with its 95% CI ``ci``, success
        rate (``None`` where not applicable), mean return, episodes and mean steps to success."""
        cells = self.cells()
        boot = stratified_bootstrap(cells, salt=0)
        with_success = self.raw_metric == "success"
        out = {}
        for task in self.tasks:
            eps = [e for e in self.episodes if e.task == task]
            steps = [e.first_success_step for e in eps if e.first_success_step is not None]
            runs = list(cells[task].values())
            if len(runs) == 1 and self.metric == "success":
                ci, method = wilson_interval(int(runs[0].sum()), runs[0].size), "wilson"
            else:
                ci, method = _ci(boot[task].mean(axis=1)), "bootstrap-runs" if len(runs) > 1 else "bootstrap"
            out[task] = {
                "kind": self.kind(task),
                "score": float(np.mean([v.mean() for v in runs])),
                "ci": ci,
                "ci_method": method,
                "runs": len(runs),
                "success": float(np.mean([bool(e.success) for e in eps])) if with_success else None,
                "mean_return": float(np.mean([e.episode_return for e in eps])),
                "episodes": len(eps),
                "mean_steps_to_success": float(np.mean(steps)) if steps else None,
            }
        return out

    def per_token(self) -> dict[str, dict[str, dict[str, Any]]]:
        """For each component and token: the mean score of the train tasks and of the test tasks with it.

        The keys name the metric: ``train_success``/``test_success``, ``train_return``/``test_return``
        or ``train_score``/``test_score`` (normalized).
        """
        per_task = self.per_task()
        label = self.metric_label
        out: dict[str, dict[str, dict[str, Any]]] = {}
        for task, tokens in self.split["tokens"].items():
            if task not in per_task:
                continue
            side = "train" if per_task[task]["kind"] == "train" else "test"
            for comp, tok in tokens.items():
                cell = out.setdefault(comp, {}).setdefault(tok, {"train": [], "test": []})
                cell[side].append(per_task[task]["score"])
        return {
            comp: {
                tok: {
                    f"train_{label}": float(np.mean(c["train"])) if c["train"] else None,
                    f"test_{label}": float(np.mean(c["test"])) if c["test"] else None,
                    "train_tasks": len(c["train"]),
                    "test_tasks": len(c["test"]),
                }
                for tok, c in sorted(toks.items())
            }
            for comp, toks in out.items()
        }

    def groups(self) -> dict[str, list[str]]:
        """The tasks of each group: ``train``, ``recombination``, ``novel`` and ``test`` (both test kinds)."""
        groups = {g: [t for t in self.tasks if self.kind(t) == g] for g in GROUPS}
        groups["test"] = groups["recombination"] + groups["novel"]
        return {g: tasks for g, tasks in groups.items() if tasks}

    def aggregates(self) -> dict[str, Any]:
        """Mean and IQM score over the tasks of each group, with CIs, and the compositional gap per kind.

        ``mean``: the mean over the group's tasks of each task's score; ``iqm``: rliable's IQM of the
        group's runs x tasks matrix; both CIs from one stratified bootstrap. ``gap[kind]`` for each
        test kind (and ``test``, both): ``difference`` (kind's mean - train's) and ``ratio`` (kind's
        mean / train's; not given for returns, whose sign is arbitrary), each with its CI; resamples
        whose train mean is <= 0 have no ratio (``ratio_undefined_fraction``).
        """
        boot = stratified_bootstrap(self.cells(), salt=1)
        matrix = self.score_matrix()
        out: dict[str, Any] = {}
        means_boot: dict[str, np.ndarray] = {}
        for g, tasks in self.groups().items():
            means_boot[g] = np.mean([boot[t].mean(axis=1) for t in tasks], axis=0)
            iqm_boot = interquartile_mean(np.concatenate([boot[t] for t in tasks], axis=1), axis=1)
            out[g] = {
                "tasks": len(tasks),
                "runs": max(matrix[t].size for t in tasks),
                "mean": float(np.mean([matrix[t].mean() for t in tasks])),
                "mean_ci": _ci(means_boot[g]),
                "iqm": interquartile_mean(np.concatenate([matrix[t] for t in tasks])),
                "iqm_ci": _ci(iqm_boot),
            }
        if "train" in out:
            gap = {}
            train_mean, train_boot = out["train"]["mean"], means_boot["train"]
            for kind in GAP_KINDS:
                if kind not in out:
                    continue
                row: dict[str, Any] = {
                    "difference": out[kind]["mean"] - train_mean,
                    "difference_ci": _ci(means_boot[kind] - train_boot),
                    "ratio": None,
                    "ratio_ci": (math.nan, math.nan),
                    "ratio_undefined_fraction": 1.0,
                }
                if self.metric != "return":
                    with np.errstate(divide="ignore", invalid="ignore"):
                        ratio_boot = np.where(train_boot > 0, means_boot[kind] / train_boot, np.nan)
                    row["ratio"] = out[kind]["mean"] / train_mean if train_mean > 0 else None
                    row["ratio_ci"] = _ci(ratio_boot)
                    row["ratio_undefined_fraction"] = float(np.mean(~np.isfinite(ratio_boot)))
                gap[kind] = row
            if gap:
                out["gap"] = gap
        return out

    def halfwidths(self, target: float | None = None) -> dict[str, dict[str, Any]]:
        """Each task's and group's CI half-width and, with ``target``, about how many episodes per task
        (one run) or runs (several) would bring it to ``target`` (a half-width shrinks as 1/sqrt(n))."""
        per_task, agg = self.per_task(), self.aggregates()
        out: dict[str, dict[str, Any]] = {}
        rows = [(t, r["ci"], r["runs"], r["episodes"] // max(r["runs"], 1)) for t, r in per_task.items()]
        for g, tasks in self.groups().items():
            runs = agg[g]["runs"]
            rows.append((f"group:{g}", agg[g]["mean_ci"], runs, min(per_task[t]["episodes"] for t in tasks) // runs))
        for name, (lo, hi), runs, episodes in rows:
            half = (hi - lo) / 2 if math.isfinite(lo) and math.isfinite(hi) else math.nan
            row: dict[str, Any] = {"halfwidth": half, "runs": runs, "episodes_per_run": episodes}
            if target is not None and math.isfinite(half):
                factor = (half / target) ** 2 if half > 0 else 0.0
                unit = "runs" if runs > 1 else "episodes_per_run"
                have = runs if runs > 1 else episodes
                row["needed"] = {unit: max(have, math.ceil(have * factor))}
            out[name] = row
        return out

    # ------------------------------------------------------------------------ normalization
    def normalized(self, random: Report, planner: Report) -> Report:
        """This report with each task scored as ``(mean - random's) / (planner's - random's)``.

        ``random`` and ``planner`` are reports of the two reference agents on the same split, env
        settings and tasks (on CompSynth: ``"random"`` and ``"planner"``); their per-task mean return
        (success on CompMW) is held fixed, so the CI is over this report's episodes only. Random
        itself scores 0 and the planner 1 by construction; an agent between them lies in (0, 1).
        """
        if self.references:
            raise ReportError("the report is normalized already")
        for role, ref in (("random", random), ("planner", planner)):
            if ref.references:
                raise ReportError(f"the {role} reference is a normalized report; give its raw report")
            if ref.split["digest"] != self.split["digest"]:
                raise ReportError(
                    f"the {role} reference is of split {ref.split['name']!r} (digest {ref.split['digest']}), this "
                    f"report of {self.split['name']!r} (digest {self.split['digest']})"
                )
            if ref.stamp.get("env_kwargs") != self.stamp.get("env_kwargs"):
                raise ReportError(
                    f"the {role} reference ran with other environment settings: {ref.stamp.get('env_kwargs')} vs "
                    f"{self.stamp.get('env_kwargs')}"
                )
            if ref.raw_metric != self.raw_metric:
                raise ReportError(f"the {role} reference scores {ref.raw_metric}, this report {self.raw_metric}")
            missing = [t for t in self.tasks if t not in ref.tasks]
            if missing:
                raise ReportError(f"the {role} reference has no episodes of tasks {missing}")
        low = {t: float(v.mean()) for t, v in random._scores().items() if t in self.tasks}
        high = {t: float(v.mean()) for t, v in planner._scores().items() if t in self.tasks}
        flat = [t for t in self.tasks if not abs(high[t] - low[t]) > 1e-9]
        if flat:
            raise ReportError(f"the references score the same on tasks {flat}: nothing to normalize by")
        references = {
            role: {
                "agent": ref.stamp.get("agent"),
                "source": ref.stamp.get("source"),
                "seeds": ref.seeds,
                "episodes_per_task": {t: sum(e.task == t for e in ref.episodes) for t in self.tasks},
                "per_task": means,
            }
            for role, ref, means in (("random", random, low), ("planner", planner, high))
        }
        return Report(dict(self.split), list(self.episodes), dict(self.stamp), references=references)

    # ------------------------------------------------------------------------ I/O
    def to_dict(self) -> dict[str, Any]:
        return _jsonable(
            {
                "format": FORMAT,
                "stamp": self.stamp,
                "split": self.split,
                "metric": self.metric,
                "references": self.references,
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
            return cls(
                split=data["split"], episodes=episodes, stamp=data.get("stamp", {}), references=data.get("references")
            )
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
        """One report from several (evaluation seeds, training runs, or the train and test phases) of the
        same split and agent.

        Refuses reports of different split digests, agents, environment settings or privileged
        access, or that hold the same episode of the same run twice: runs evaluated on the same
        episodes merge when their records name their runs (``evaluate(run=...)``). Package
        versions, renderer and run settings may differ: the merged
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
            if bool(r.stamp.get("privileged")) != bool(first.stamp.get("privileged")):
                raise ReportError(
                    "cannot merge privileged results (the agent read the true state) with unprivileged ones: "
                    f"{first.stamp.get('source', '?')} privileged={bool(first.stamp.get('privileged'))}, "
                    f"{r.stamp.get('source', '?')} privileged={bool(r.stamp.get('privileged'))}"
                )
            if r.references != first.references:
                raise ReportError("cannot merge reports normalized by different references (or normalized with raw)")
            if r.stamp.get("env_kwargs") != first.stamp.get("env_kwargs"):
                raise ReportError(
                    f"cannot merge reports with different environment settings: {first.stamp.get('env_kwargs')} "
                    f"vs {r.stamp.get('env_kwargs')}"
                )
        seen: set[tuple[str | None, str, int, int]] = set()
        episodes: list[EpisodeRecord] = []
        for r in reports:
            for e in r.episodes:
                key = (e.run, e.task, e.seed, e.episode)
                if key in seen:
                    run = "an unnamed run" if e.run is None else f"run {e.run!r}"
                    raise ReportError(
                        f"episode {e.episode} of task {e.task!r} with seed {e.seed} of {run} appears twice; to merge "
                        "training runs evaluated on the same episodes, name each run (compenv.evaluate(..., run=ID), "
                        "compenv eval --run ID)"
                    )
                seen.add(key)
                episodes.append(e)
        split = dict(first.split)
        split["kinds"] = {k: v for r in reports for k, v in r.split["kinds"].items()}
        split["tokens"] = {k: v for r in reports for k, v in r.split["tokens"].items()}
        stamp = dict(first.stamp)
        stamp["phases"] = sorted({p for r in reports for p in r.stamp.get("phases", [])})
        stamp["seeds"] = sorted({s for r in reports for s in r.stamp.get("seeds", [])})
        stamp["runs"] = sorted({e.run for e in episodes if e.run is not None})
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
        merged = cls(split=split, episodes=episodes, stamp=stamp, references=first.references)
        merged.raw_metric  # noqa: B018 - refuses a merge of success-scored with return-scored episodes
        return merged

    # ------------------------------------------------------------------------ text
    def table(self) -> str:
        """Per-task and aggregate results as a plain-text table, with a line on what the numbers are."""
        label = self.metric_label
        lines = [f"{'task':24s} {'kind':14s} {label:>8s} {'95% CI':>16s} {'return':>9s} {'episodes':>8s}"]
        if self.stamp.get("mixed"):
            listed = "; ".join(f"{k}: {v}" for k, v in self.stamp["mixed"].items())
            lines.insert(0, f"note: merged from reports that differ in {listed}")
        for task, row in self.per_task().items():
            lo, hi = row["ci"]
            lines.append(
                f"{task:24s} {row['kind']:14s} {row['score']:8.2f} {f'[{lo:.2f}, {hi:.2f}]':>16s} "
                f"{row['mean_return']:9.1f} {row['episodes']:8d}"
            )
        agg = self.aggregates()
        lines.append("")
        for g in (*GROUPS, "test"):
            if g in agg:
                a = agg[g]
                runs = f", {a['runs']} runs" if a["runs"] > 1 else ""
                lines.append(
                    f"{g:14s} mean {a['mean']:.2f} [{a['mean_ci'][0]:.2f}, {a['mean_ci'][1]:.2f}]  "
                    f"IQM {a['iqm']:.2f} [{a['iqm_ci'][0]:.2f}, {a['iqm_ci'][1]:.2f}]  ({a['tasks']} tasks{runs})"
                )
        for kind, gap in agg.get("gap", {}).items():
            lo, hi = gap["difference_ci"]
            text = f"compositional gap, {kind} - train: {gap['difference']:.2f} [{lo:.2f}, {hi:.2f}]"
            if self.metric != "return":
                ratio, (lo, hi) = gap["ratio"], gap["ratio_ci"]
                text += f"; {kind} / train: " + (
                    f"undefined (train {label} 0)" if ratio is None else f"{ratio:.2f} [{lo:.2f}, {hi:.2f}]"
                )
            lines.append(text)
        lines += ["", *(f"({line})" for line in self.notes())]
        return "\n".join(lines)

    def notes(self) -> list[str]:
        """One line each on what the numbers of :meth:`table` and the markdown report mean."""
        methods = sorted({row["ci_method"] for row in self.per_task().values()})
        runs = self.runs
        return [
            METRIC_NOTES[self.metric],
            "per-task CIs: " + ", ".join(CI_METHODS[m] for m in methods),
            f"{len(runs)} training run(s) x {len(self.seeds)} evaluation seed(s); group CIs: stratified bootstrap "
            + ("over runs, then episodes within run and task" if len(runs) > 1 else "over episodes within task"),
            "IQM: rliable's, the 25% trimmed mean of the runs x tasks scores; gap: a test kind's mean minus (and "
            "over) train's",
            f"privileged: {'yes, the agent read the true state' if self.stamp.get('privileged') else 'no'}",
            *self._variation_note(),
        ]

    def _variation_note(self) -> list[str]:
        variations = (self.stamp.get("env_kwargs") or {}).get("variations")
        if self.split.get("family", "metaworld") != "metaworld" or variations is None:
            return []
        if variations == "metaworld":
            return ["goal variations: Meta-World's 50 pre-sampled ones per task (episode i: variation i % 50)"]
        return ["goal variations: continuous, a fresh one drawn from each episode's seed"]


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
        ci = _ci(_bootstrap_task_rates({task: scores}, salt=0)[task])
    return {
        "budget": int(budget),
        "score": float(scores.mean()),
        "success": float(scores.mean()) if with_success else None,
        "ci": ci,
        "mean_return": float(np.mean([r.episode_return for r in records])),
        "episodes": len(records),
    }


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
        return _jsonable(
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
