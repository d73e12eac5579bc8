"""Argument checks shared by the suite's modules: a bad value named, with what is allowed."""

from __future__ import annotations

import difflib
from collections.abc import Iterable
from typing import Any

import numpy as np


def bool_value(name: str, value: Any) -> bool:
    """``value`` as a bool if it is one (Python's or NumPy's), else a ``ValueError`` naming it:
    a string such as ``"maybe"`` or ``"false"`` would otherwise read as true."""
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be True or False, got {value!r}")
    return bool(value)


def horizon_spec(spec: Any, horizon: int) -> Any:
    """``spec`` (a Gymnasium ``EnvSpec`` or None) with ``max_episode_steps`` set to the env's own
    ``horizon`` when it has none, so that ``env.spec.max_episode_steps`` says where episodes end."""
    import dataclasses

    if spec is None or spec.max_episode_steps is not None:
        return spec
    return dataclasses.replace(spec, max_episode_steps=int(horizon))


def int_at_least(name: str, value: Any, minimum: int) -> int:
    """``value`` as an int if it is one (not a bool) and ``>= minimum``, else a ``ValueError`` naming it."""
    if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < minimum:
        allowed = {0: "a non-negative int", 1: "a positive int"}.get(minimum, f"an int >= {minimum}")
        raise ValueError(f"{name} must be {allowed}, got {value!r}")
    return int(value)


def closest(name: str, known: Iterable[str], n: int = 3) -> list[str]:
    """The known names closest to ``name`` (for "did you mean" messages)."""
    return difflib.get_close_matches(name, list(known), n=n, cutoff=0.5)


def did_you_mean(name: str, known: Iterable[str], n: int = 3, sentence: bool = False) -> str:
    """The one "did you mean" hint: `` (did you mean 'a', 'b'?)`` (or `` Did you mean 'a'?`` as a
    ``sentence``) for the known names closest to ``name``; empty where none is close."""
    near = closest(str(name), [str(k) for k in known], n=n)
    if not near:
        return ""
    names = ", ".join(repr(k) for k in near)
    return f" Did you mean {names}?" if sentence else f" (did you mean {names}?)"


def comma_list(text: str | None) -> list[str] | None:
    """``"a, b,,c"`` -> ``["a", "b", "c"]`` (a command line's comma-separated names); ``None`` or empty -> ``None``."""
    names = [t.strip() for t in (text or "").split(",") if t.strip()]
    return names or None
