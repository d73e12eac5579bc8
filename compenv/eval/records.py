"""An evaluated episode's record, the one reader of records from files (each field checked), and what
JSON can hold of a report's numbers."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np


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
    #: whether the task was solved at the episode's last step (the criterion of benchmarks that score
    #: the final state, e.g. the tdmpc2 repository's Meta-World results); ``None`` where the env reports
    #: no success, and in records written before the field existed
    final_success: bool | None = None


#: What each field of an episode record holds in a file, and what is allowed there.
_FIELDS: dict[str, tuple[tuple[type, ...], str]] = {
    "task": ((str,), "a task name"),
    "episode": ((int,), "an int"),
    "seed": ((int,), "an int"),
    "reset_seed": ((int,), "an int"),
    "success": ((bool, type(None)), "true, false or null (not applicable)"),
    "episode_return": ((int, float, type(None)), "a number"),
    "length": ((int,), "an int"),
    "first_success_step": ((int, type(None)), "an int or null"),
    "run": ((str, type(None)), "a string or null"),
    "final_success": ((bool, type(None)), "true, false or null (not applicable, or not recorded)"),
}
_REQUIRED = ("task", "episode", "seed", "reset_seed", "success", "episode_return", "length", "first_success_step")


def episode_from_dict(data: Any, where: str) -> EpisodeRecord:
    """One episode record read from a file, each field checked: a clear error names ``where`` and the field."""
    if not isinstance(data, dict):
        raise ReportError(f"{where}: an episode is an object with fields {', '.join(_FIELDS)}, got {data!r}")
    missing = [k for k in _REQUIRED if k not in data]
    unknown = sorted(set(data) - set(_FIELDS))
    if missing or unknown:
        allowed = ", ".join(_FIELDS)
        raise ReportError(f"{where}: episode fields missing {missing}, unknown {unknown}; allowed: {allowed}")
    for key, value in data.items():
        types, allowed = _FIELDS[key]
        if not isinstance(value, types) or (isinstance(value, bool) and bool not in types):
            raise ReportError(f"{where}: field {key!r} is {value!r}; allowed: {allowed}")
    if data["episode_return"] is None:  # written for a non-finite return
        data = {**data, "episode_return": math.nan}
    return EpisodeRecord(**data)


def jsonable(value: Any) -> Any:
    """``value`` as JSON can hold it: NaN and infinities as ``None``, tuples as lists, NumPy scalars as numbers."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value
