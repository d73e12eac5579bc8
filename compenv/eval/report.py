"""Reports of the evaluation protocol: per task, per token, seen vs unseen, with confidence intervals.

A :class:`Report` holds every episode record and the stamp of what affects results; all summary
numbers are computed from the records, so a report read back from JSON, or merged from several
seeds or training runs, gives the same tables.

The summaries are computed by :mod:`compenv.eval.summary` (once per report: they are kept) with
the statistics of :mod:`compenv.eval.stats`; their text by :mod:`compenv.eval.text`. Statistics
follow rliable (Agarwal et al., 2021). Each record names its training ``run`` apart from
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

import copy
import json
import os
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from compenv.eval import summary
from compenv.eval.compat import (
    AGENT_IDENTITY,
    agent_fingerprints,
    agent_label,
    check_compatible,
    check_same_agent,
    merged_fingerprint,
)
from compenv.eval.records import EpisodeRecord, ReportError, episode_from_dict, jsonable
from compenv.eval.summary import GAP_KINDS, GROUPS
from compenv.eval.text import report_notes, report_table
from compenv.io import atomic_write_text

__all__ = [
    "FORMAT",
    "GAP_KINDS",
    "GROUPS",
    "AGENT_IDENTITY",
    "EpisodeRecord",
    "Report",
    "ReportError",
    "agent_fingerprints",
    "agent_label",
    "check_compatible",
    "check_same_agent",
    "episode_from_dict",
    "jsonable",
]

FORMAT = "compenv-report/1"
METRICS = ("success", "return", "normalized")
#: What each metric's per-task value is called in tables and in :meth:`Report.per_token`'s keys.
METRIC_LABELS = {"success": "success", "return": "return", "normalized": "score"}
#: What each metric's value is called on a plot's axis and in a results table.
METRIC_AXIS_LABELS = {"success": "success rate", "return": "mean return", "normalized": "normalized score"}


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
    #: ``{task: [video file paths]}``: the episodes recorded as mp4 (``compenv eval --video N``), relative
    #: to the report's folder once written beside it
    videos: dict[str, list[str]] = field(default_factory=dict)
    #: summaries computed from the records, kept while they do not change (:meth:`_cached`)
    _cache: dict[str, Any] = field(default_factory=dict, init=False, repr=False, compare=False)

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

    def episode_score(self, e: EpisodeRecord) -> float:
        """One episode's score under :attr:`metric`: its success (0/1), return, or normalized return."""
        value = float(e.success) if self.raw_metric == "success" else float(e.episode_return)
        if self.references:
            low, high = self.references["random"]["per_task"][e.task], self.references["planner"]["per_task"][e.task]
            value = (value - low) / (high - low)
        return value

    def cells(self) -> dict[str, dict[str, np.ndarray]]:
        """``{task: {run: episode scores}}``, runs in sorted order, episodes in (seed, episode) order."""
        return {t: {r: v.copy() for r, v in runs.items()} for t, runs in self._cached("cells", self._cells).items()}

    def _cells(self) -> dict[str, dict[str, np.ndarray]]:
        by_success = self.raw_metric == "success"
        out: dict[str, dict[str, list[float]]] = {}
        for e in sorted(self.episodes, key=lambda e: (e.run or "", e.seed, e.episode)):
            value = float(e.success) if by_success else float(e.episode_return)
            out.setdefault(e.task, {}).setdefault(e.run or "", []).append(value)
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
    def _cached(self, name: str, compute: Callable[[], Any]) -> Any:
        """``compute()``, once per content: kept until the records, references or split change."""
        key = (tuple(self.episodes), id(self.references), id(self.split))
        if self._cache.get("key") != key:
            self._cache.clear()
            self._cache["key"] = key
        if name not in self._cache:
            self._cache[name] = compute()
        return self._cache[name]

    def per_task(self) -> dict[str, dict[str, Any]]:
        """For each task: kind, ``score`` (the :attr:`metric`'s value) with its 95% CI ``ci``, success
        rate (``None`` where not applicable), mean return, episodes and mean steps to success."""
        return copy.deepcopy(self._cached("per_task", lambda: summary.per_task(self)))

    def per_token(self) -> dict[str, dict[str, dict[str, Any]]]:
        """For each component and token: the mean score of the train tasks and of the test tasks with it.

        The keys name the metric: ``train_success``/``test_success``, ``train_return``/``test_return``
        or ``train_score``/``test_score`` (normalized).
        """
        tasks = self._cached("per_task", lambda: summary.per_task(self))
        return copy.deepcopy(self._cached("per_token", lambda: summary.per_token(self, tasks)))

    def groups(self) -> dict[str, list[str]]:
        """The tasks of each group: ``train``, ``recombination``, ``novel`` and ``test`` (both test kinds)."""
        return summary.groups(self)

    def aggregates(self) -> dict[str, Any]:
        """Mean and IQM score over the tasks of each group, with CIs, and the compositional gap per kind
        (:func:`compenv.eval.summary.aggregates`)."""
        return copy.deepcopy(self._cached("aggregates", lambda: summary.aggregates(self)))

    def halfwidths(self, target: float | None = None) -> dict[str, dict[str, Any]]:
        """Each task's and group's CI half-width and, with ``target``, about how many episodes per task
        (one run) or runs (several) would bring it to ``target`` (a half-width shrinks as 1/sqrt(n))."""
        tasks = self._cached("per_task", lambda: summary.per_task(self))
        agg = self._cached("aggregates", lambda: summary.aggregates(self))
        return summary.halfwidths(tasks, agg, self.groups(), target)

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
            check_compatible(self, ref, "normalize", role)
            missing = [t for t in self.tasks if t not in ref.tasks]
            if missing:
                raise ReportError(f"the {role} reference has no episodes of tasks {missing}")
        low = {t: float(v) for t, v in random._scores().items() if t in self.tasks}
        high = {t: float(v) for t, v in planner._scores().items() if t in self.tasks}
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
        return Report(
            dict(self.split), list(self.episodes), dict(self.stamp), references=references, videos=dict(self.videos)
        )

    # ------------------------------------------------------------------------ I/O
    def to_dict(self) -> dict[str, Any]:
        return jsonable(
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
                **({"videos": self.videos} if self.videos else {}),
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
        split, episodes = data.get("split"), data.get("episodes")
        if not isinstance(split, dict) or not all(isinstance(split.get(k), dict) for k in ("kinds", "tokens")):
            raise ReportError(f"{source}: malformed report (its 'split' needs the maps 'kinds' and 'tokens')")
        if not isinstance(episodes, list) or not episodes:
            raise ReportError(f"{source}: the report has no episodes ('episodes' is {episodes!r}): nothing to report")
        records = [episode_from_dict(e, f"{source}: episode {i}") for i, e in enumerate(episodes)]
        for i, e in enumerate(records):
            if e.task not in split["kinds"] or e.task not in split["tokens"]:
                raise ReportError(
                    f"{source}: episode {i} is of task {e.task!r}, which the report's split does not list "
                    f"(its tasks: {', '.join(split['kinds'])})"
                )
        videos = data.get("videos") or {}
        if not isinstance(videos, dict) or not all(
            isinstance(v, list) and all(isinstance(p, str) for p in v) for v in videos.values()
        ):
            raise ReportError(f"{source}: malformed report (its 'videos' must map tasks to lists of file paths)")
        return cls(
            split=split,
            episodes=records,
            stamp=data.get("stamp", {}),
            references=data.get("references"),
            videos={str(t): list(v) for t, v in videos.items()},
        )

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
            check_compatible(first, r, "merge")
        seen: set[tuple[str | None, str, int, int]] = set()
        episodes: list[EpisodeRecord] = []
        for r in reports:
            for e in r.episodes:
                key = (e.run, e.task, e.seed, e.episode)
                if key in seen:
                    run = "an unnamed run" if e.run is None else f"run {e.run!r}"
                    known = all(k in r.stamp for r in reports for k in AGENT_IDENTITY)
                    hint = (
                        "if these are training runs of one agent, name each run"
                        if known
                        else "these reports do not say whether they are of one agent; if they are training runs of "
                        "one agent, name each run"
                    )
                    raise ReportError(
                        f"episode {e.episode} of task {e.task!r} with seed {e.seed} of {run} appears twice; {hint} "
                        "(compenv.evaluate(..., run=ID), compenv eval --run ID); different agents are not merged "
                        "but compared (compenv report A.json B.json)"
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
        fingerprints = {run: fp for r in reports for run, fp in agent_fingerprints(r).items()}
        if fingerprints and all(agent_fingerprints(r) for r in reports):
            stamp["agent_fingerprints"] = fingerprints
            stamp["agent_fingerprint"] = merged_fingerprint(fingerprints)
        else:  # a report without fingerprints among them: the merged one cannot say what each run was
            stamp.pop("agent_fingerprint", None)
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
        videos: dict[str, list[str]] = {}
        for r in reports:
            for task, paths in r.videos.items():
                videos.setdefault(task, []).extend(p for p in paths if p not in videos.get(task, []))
        merged = cls(split=split, episodes=episodes, stamp=stamp, references=first.references, videos=videos)
        merged.raw_metric  # noqa: B018 - refuses a merge of success-scored with return-scored episodes
        return merged

    # ------------------------------------------------------------------------ text
    def table(self) -> str:
        """Per-task and aggregate results as a plain-text table, with a line on what the numbers are."""
        return report_table(self)

    def notes(self) -> list[str]:
        """One line each on what the numbers of :meth:`table` and the markdown report mean."""
        return report_notes(self)
