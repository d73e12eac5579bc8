"""A leaderboard's boards: one per split with a row per agent, from report files any agent's evaluation wrote.

A row is one agent, told apart by its name and fingerprint (``stamp["agent_name"]`` and
``stamp["agent_fingerprint"]``; a report written before they existed is named by ``stamp["agent"]``
and has no fingerprint); the reports of one agent (its evaluation seeds, its named training runs,
its phases) merge into one row (:meth:`compenv.eval.report.Report.merge`), so its runs are the
runs of rliable's runs x tasks matrix. Training seeds of one agent are different checkpoints, so
different fingerprints: reports of one name whose episodes all name their training run
(``compenv eval --run ID``), each fingerprint its own runs, are the runs of one agent and merge
into one row that lists each run's fingerprint; without run names, two fingerprints are two rows.
Each row gives, per kind (train, recombination, novel) and for the test tasks together, the IQM
and the mean score with their 95% stratified-bootstrap intervals (:meth:`Report.aggregates`, the
protocol's one bootstrap), the train-test gap, and every task's score with its interval.

Rows are put side by side only when their numbers mean the same thing: the same split (its
digest), the same score, and the same environment settings one by one (observation mode, size,
camera, action repeat and with it the episode's step limit, ...). Anything else is refused, naming
the setting and both values; :func:`compenv.eval.compat.check_compatible` has the last word.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

from compenv.eval.compat import check_compatible
from compenv.eval.report import GROUPS, Report, ReportError, jsonable

__all__ = [
    "FORMAT",
    "Board",
    "Row",
    "agent_identity",
    "build_boards",
    "comparable_settings",
    "read_reports",
]

FORMAT = "compenv-leaderboard/1"
#: The columns of a row: the test tasks together, then each kind.
COLUMNS = ("test", *GROUPS)


def agent_identity(report: Report) -> tuple[str, str | None]:
    """The agent's name and fingerprint; a report without them: ``stamp["agent"]`` and no fingerprint."""
    stamp = report.stamp
    name = stamp.get("agent_name") or stamp.get("agent") or "unnamed agent"
    return str(name), stamp.get("agent_fingerprint")


@lru_cache(maxsize=64)
def _step_limit(task: str, settings: str) -> int | None:
    """The episode's step limit of ``task`` under the JSON ``settings`` (``env.spec.max_episode_steps``)."""
    from compenv.registration import make

    kwargs = json.loads(settings)
    if "obs_mode" in kwargs and kwargs["obs_mode"] != "state" and "action_repeat" in kwargs:
        kwargs["obs_mode"] = "state"  # the limit does not depend on what is observed: no renderer needed
    try:
        env = make(task, **kwargs)
    except Exception:  # noqa: BLE001 - a task or setting this version does not know: the limit is not known
        return None
    try:
        return int(env.unwrapped.max_episode_steps)
    finally:
        env.close()


def comparable_settings(report: Report) -> dict[str, Any]:
    """What must be the same for two rows to be compared: split and digest, score, normalization,
    each environment setting, and the episode's step limit that they give."""
    env = report.stamp.get("env_kwargs")
    settings: dict[str, Any] = {
        "split": report.split["name"],
        "split digest": report.split["digest"],
        "scored by": report.metric,
        "normalized by": (
            {role: ref.get("agent") for role, ref in report.references.items()} if report.references else None
        ),
    }
    if isinstance(env, dict):
        settings.update({f"env {k}": v for k, v in sorted(env.items())})
        settings["max_episode_steps"] = _step_limit(report.tasks[0], json.dumps(env, sort_keys=True))
    else:
        settings["env settings"] = None
    return settings


def _shown(report: Report) -> str:
    name, fingerprint = agent_identity(report)
    return f"{name!r} ({(fingerprint or 'no fingerprint')[:19]}; {report.stamp.get('source', '?')})"


def check_comparable(a: Report, b: Report) -> None:
    """Refuse, naming the setting and both values, two reports whose rows cannot stand in one table."""
    ours, theirs = comparable_settings(a), comparable_settings(b)
    for key in dict.fromkeys([*ours, *theirs]):
        mine, other = ours.get(key, "not stamped"), theirs.get(key, "not stamped")
        if mine != other:
            raise ReportError(
                f"rows not comparable: {key} is {mine!r} for {_shown(a)} but {other!r} for {_shown(b)}; "
                "a leaderboard compares agents evaluated the same way (evaluate both with the same settings)"
            )
    check_compatible(a, b, "compare")


def read_reports(paths: Iterable[str | os.PathLike]) -> list[Report]:
    """Each report file, read and checked, with its path as ``stamp["source"]``."""
    out = []
    for path in paths:
        report = Report.from_json(path)
        report.stamp["source"] = os.fspath(path)
        out.append(report)
    if not out:
        raise ReportError("no report files given")
    return out


def _interval(ci: Sequence[float | None]) -> tuple[float | None, float | None]:
    lo, hi = ci
    ok = lo is not None and hi is not None and math.isfinite(lo) and math.isfinite(hi)
    return (float(lo), float(hi)) if ok else (None, None)


@dataclass
class Row:
    """One agent's merged report and the numbers of its row."""

    name: str
    fingerprint: str | None
    report: Report
    sources: list[str]
    groups: dict[str, dict[str, Any]] = field(default_factory=dict)
    gap: dict[str, dict[str, Any]] = field(default_factory=dict)
    tasks: dict[str, dict[str, Any]] = field(default_factory=dict)

    @classmethod
    def of(cls, reports: Sequence[Report]) -> Row:
        merged = Report.merge(reports) if len(reports) > 1 else reports[0]
        name, fingerprint = agent_identity(reports[0])
        agg = merged.aggregates()
        groups = {
            g: {
                "tasks": agg[g]["tasks"],
                "runs": agg[g]["runs"],
                "iqm": agg[g]["iqm"],
                "iqm_ci": _interval(agg[g]["iqm_ci"]),
                "mean": agg[g]["mean"],
                "mean_ci": _interval(agg[g]["mean_ci"]),
            }
            for g in COLUMNS
            if g in agg
        }
        gap = {
            kind: {"difference": row["difference"], "difference_ci": _interval(row["difference_ci"])}
            for kind, row in agg.get("gap", {}).items()
        }
        tasks = {
            t: {
                "kind": r["kind"],
                "score": r["score"],
                "ci": _interval(r["ci"]),
                "episodes": r["episodes"],
                "runs": r["runs"],
            }
            for t, r in merged.per_task().items()
        }
        sources = [str(r.stamp.get("source", "?")) for r in reports]
        return cls(name, fingerprint, merged, sources, groups, gap, tasks)

    @property
    def label(self) -> str:
        """The row's name as shown: with the start of its fingerprint (or its runs' count)."""
        if self.fingerprint and self.fingerprint.startswith("runs:"):
            return f"{self.name} ({self.fingerprint.count('=')} runs)"
        return self.name + (f" ({short(self.fingerprint)})" if self.fingerprint else "")

    def sort_key(self) -> tuple[float, float]:
        """Rows rank by the test tasks' IQM, then the train tasks' (a row without them ranks last)."""
        test = self.groups.get("test", {}).get("iqm")
        train = self.groups.get("train", {}).get("iqm")
        return (-(test if test is not None else -math.inf), -(train if train is not None else -math.inf))

    def facts(self) -> dict[str, Any]:
        """What the row rests on: runs, seeds, episodes per task, phases, privileged access, files."""
        r = self.report
        per_task = sorted({v["episodes"] for v in self.tasks.values()})
        return {
            "runs": len(r.runs),
            "seeds": r.seeds,
            "episodes per task": per_task[0] if len(per_task) == 1 else f"{per_task[0]}-{per_task[-1]}",
            "phases": sorted({"train" if v["kind"] == "train" else "test" for v in self.tasks.values()}),
            "privileged": bool(r.stamp.get("privileged")),
            "compenv": (r.stamp.get("versions") or {}).get("compenv", "?"),
        }

    def to_dict(self) -> dict[str, Any]:
        return jsonable(
            {
                "agent_name": self.name,
                "agent_fingerprint": self.fingerprint,
                "sources": self.sources,
                **self.facts(),
                "groups": self.groups,
                "gap": self.gap,
                "per_task": self.tasks,
            }
        )


def short(fingerprint: str) -> str:
    """The start of a fingerprint that tells rows apart: ``sha256:0123abcd``."""
    algo, _, digest = fingerprint.partition(":")
    return f"{algo}:{digest[:8]}" if digest else fingerprint[:15]


@dataclass
class Board:
    """One split's leaderboard: its rows, ranked, and the settings every row shares."""

    split: str
    settings: dict[str, Any]
    rows: list[Row]
    kinds: dict[str, str]

    @property
    def metric(self) -> str:
        return self.settings["scored by"]

    def to_dict(self) -> dict[str, Any]:
        return jsonable(
            {
                "format": FORMAT,
                "split": self.split,
                "settings": self.settings,
                "kinds": self.kinds,
                "rows": [r.to_dict() for r in self.rows],
            }
        )


def _run_ids(reports: Sequence[Report]) -> set[str] | None:
    """The training runs the reports' episodes name, or ``None`` when an episode names none."""
    runs = {e.run for r in reports for e in r.episodes}
    return None if None in runs else runs  # type: ignore[return-value]


def _runs_of_one_agent(by_agent: dict[tuple[str, str | None], list[Report]]) -> list[list[Report]]:
    """The reports of each row: those of one name and fingerprint, and of one name across fingerprints
    where every fingerprint's episodes name their own training runs (the seeds of one agent)."""
    by_name: dict[str, list[tuple[str | None, list[Report]]]] = {}
    for (name, fingerprint), reports in by_agent.items():
        by_name.setdefault(name, []).append((fingerprint, reports))
    out = []
    for entries in by_name.values():
        runs = [_run_ids(reports) for _, reports in entries]
        seen: list[str] = [run for ids in runs if ids is not None for run in ids]
        if len(entries) > 1 and all(r is not None for r in runs) and len(seen) == len(set(seen)):
            fingerprints = {run: fp for (fp, _), ids in zip(entries, runs, strict=True) for run in ids}  # type: ignore[union-attr]
            combined = "runs:" + ",".join(f"{run}={fp}" for run, fp in sorted(fingerprints.items()))
            out.append([_with_fingerprint(r, combined) for _, reports in entries for r in reports])
        else:
            out.extend(reports for _, reports in entries)
    return out


def _with_fingerprint(report: Report, fingerprint: str) -> Report:
    """A copy of ``report`` whose stamp names ``fingerprint`` (the runs' fingerprints of its row)."""
    return Report(dict(report.split), list(report.episodes), {**report.stamp, "agent_fingerprint": fingerprint},
                  references=report.references)  # fmt: skip


def build_boards(reports: Sequence[Report]) -> list[Board]:
    """One board per split named in ``reports``: the reports of one agent merge into its row; rows
    that are not comparable (:func:`check_comparable`) are refused."""
    by_split: dict[str, list[Report]] = {}
    for r in reports:
        by_split.setdefault(r.split["name"], []).append(r)
    boards = []
    for split, group in by_split.items():
        first = group[0]
        for other in group[1:]:
            check_comparable(first, other)
        by_agent: dict[tuple[str, str | None], list[Report]] = {}
        for r in group:
            by_agent.setdefault(agent_identity(r), []).append(r)
        rows = sorted((Row.of(rs) for rs in _runs_of_one_agent(by_agent)), key=Row.sort_key)
        kinds: dict[str, str] = {}
        for row in rows:
            kinds.update({t: v["kind"] for t, v in row.tasks.items()})
        order = sorted(kinds, key=lambda t: (GROUPS.index(kinds[t]), t))
        boards.append(Board(split, comparable_settings(first), rows, {t: kinds[t] for t in order}))
    return boards


# ------------------------------------------------------------------------------------ text
