"""Whether reports can be put together: one agent (its name and fingerprints), one split, the same
environment settings, and what merging, normalizing or comparing asks beyond that.

:func:`check_compatible` is the one check that :meth:`compenv.eval.report.Report.merge`,
:meth:`~compenv.eval.report.Report.normalized`, :mod:`compenv.eval.compare`, the references and
the leaderboard ask; its errors name both reports and the difference.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from typing import Any, Protocol

from compenv.eval.records import EpisodeRecord, ReportError


class Report(Protocol):
    """What these checks read of a report (:class:`compenv.eval.report.Report`, which imports them)."""

    split: dict[str, Any]
    stamp: dict[str, Any]
    references: dict[str, Any] | None
    episodes: Sequence[EpisodeRecord]

    @property
    def raw_metric(self) -> str: ...

    @property
    def metric(self) -> str: ...


__all__ = [
    "AGENT_IDENTITY",
    "PURPOSES",
    "agent_fingerprints",
    "agent_label",
    "check_compatible",
    "check_same_agent",
    "merged_fingerprint",
]


#: What :func:`check_compatible` asks of two reports, by what is done with them.
PURPOSES = ("merge", "normalize", "compare")


def _where(report: Report) -> str:
    return f"{report.split['name']!r} (digest {report.split['digest']}) from {report.stamp.get('source', '?')}"


#: The stamp's identity of the evaluated agent (:mod:`compenv.eval.identity`); reports written before
#: they existed lack them, and are then told apart by ``stamp["agent"]`` alone.
AGENT_IDENTITY = ("agent_name", "agent_fingerprint")


def _agent_shown(report: Report) -> str:
    stamp = report.stamp
    fingerprint = str(stamp.get("agent_fingerprint", "?"))
    return f"{stamp.get('agent_name', stamp.get('agent'))!r} ({fingerprint[:19]}, {stamp.get('source', '?')})"


def agent_label(report: Report) -> str:
    """The agent a report is of, as one line: its name, and its fingerprint's start where it has one (reports
    of one label are of one agent; those written before agents had fingerprints are told apart by name)."""
    stamp = report.stamp
    name = str(stamp.get("agent_name", stamp.get("agent")))
    fingerprint = stamp.get("agent_fingerprint")
    return f"{name} ({str(fingerprint)[:19]})" if fingerprint else name


def agent_fingerprints(report: Report) -> dict[str, str]:
    """The fingerprint of what was evaluated in each training run of a report, ``{run: fingerprint}`` (``""``:
    the unnamed run); empty for a report written before agents had fingerprints."""
    stamp = report.stamp
    if isinstance(stamp.get("agent_fingerprints"), dict):
        return dict(stamp["agent_fingerprints"])
    if "agent_fingerprint" not in stamp:
        return {}
    return {e.run or "": str(stamp["agent_fingerprint"]) for e in report.episodes}


def check_same_agent(a: Report, b: Report) -> None:
    """Refuse, naming both, two reports of different agents: their names differ, or, for one training run
    (the same ``run``, or both unnamed), what was evaluated (its fingerprint). Each training run of one agent
    is its own checkpoint: runs named apart (``--run ID``) may differ in fingerprint. Reports written before
    agents had names and fingerprints are checked where both have them."""
    if "agent_name" in a.stamp and "agent_name" in b.stamp and a.stamp["agent_name"] != b.stamp["agent_name"]:
        raise ReportError(
            f"cannot merge reports of different agents: {_agent_shown(a)} and {_agent_shown(b)} have different "
            "names; compare them instead (compenv report A.json B.json)"
        )
    ours, theirs = agent_fingerprints(a), agent_fingerprints(b)
    clash = sorted(r for r in set(ours) & set(theirs) if ours[r] != theirs[r])
    if clash:
        run = "an unnamed run" if clash[0] == "" else f"run {clash[0]!r}"
        raise ReportError(
            f"cannot merge reports of different agents: {_agent_shown(a)} and {_agent_shown(b)} evaluated other "
            f"things (fingerprints) as {run}; compare them instead (compenv report A.json B.json), or, if they "
            "are training runs of one agent, evaluate each with its own --run ID"
        )


def merged_fingerprint(fingerprints: dict[str, str]) -> str:
    """One fingerprint for the runs of a merged report: theirs if they share one, else a digest of them all."""
    if len(set(fingerprints.values())) == 1:
        return next(iter(fingerprints.values()))
    blob = json.dumps(sorted(fingerprints.items())).encode()
    return f"sha256:{hashlib.sha256(blob).hexdigest()}"


def check_compatible(a: Report, b: Report, purpose: str, role: str = "") -> None:
    """Refuse, naming the difference, two reports that cannot be put together for ``purpose``.

    Every purpose (:data:`PURPOSES`) needs one split (its digest) and the same environment
    settings. ``"merge"`` also needs one agent, the same privileged access and the same
    normalization; ``"normalize"`` (``b``: the reference named ``role``, a raw report) the same raw
    metric; ``"compare"`` the same metric.
    """
    if purpose not in PURPOSES:
        raise ValueError(f"unknown purpose {purpose!r}; allowed: {', '.join(PURPOSES)}")
    verb = {"merge": "merge", "normalize": "normalize by", "compare": "compare"}[purpose]
    if purpose == "normalize" and b.references:
        raise ReportError(f"the {role} reference is a normalized report; give its raw report")
    if a.split["digest"] != b.split["digest"]:
        if role:
            raise ReportError(f"the {role} reference is of split {_where(b)}, this report of {_where(a)}")
        raise ReportError(f"cannot {verb} reports of different splits: {_where(a)} and {_where(b)}")
    if a.stamp.get("env_kwargs") != b.stamp.get("env_kwargs"):
        ours, theirs = a.stamp.get("env_kwargs"), b.stamp.get("env_kwargs")
        if role:
            raise ReportError(f"the {role} reference ran with other environment settings: {theirs} vs {ours}")
        raise ReportError(f"cannot {verb} reports with different environment settings: {ours} vs {theirs}")
    if purpose == "merge":
        check_same_agent(a, b)
        if a.stamp.get("agent") != b.stamp.get("agent"):
            raise ReportError(
                f"cannot merge reports of different agents: {a.stamp.get('agent')!r} and {b.stamp.get('agent')!r}"
            )
        if bool(a.stamp.get("privileged")) != bool(b.stamp.get("privileged")):
            raise ReportError(
                "cannot merge privileged results (the agent read the true state) with unprivileged ones: "
                f"{a.stamp.get('source', '?')} privileged={bool(a.stamp.get('privileged'))}, "
                f"{b.stamp.get('source', '?')} privileged={bool(b.stamp.get('privileged'))}"
            )
        if a.references != b.references:
            raise ReportError("cannot merge reports normalized by different references (or normalized with raw)")
    elif purpose == "normalize" and a.raw_metric != b.raw_metric:
        raise ReportError(f"the {role or 'other'} report scores {b.raw_metric}, this report {a.raw_metric}")
    elif purpose == "compare" and a.metric != b.metric:
        raise ReportError(f"cannot compare a report scored by {a.metric} with one scored by {b.metric}")
