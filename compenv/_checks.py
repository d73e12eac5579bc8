"""Argument checks shared by the suite's modules: a bad value named, with what is allowed."""

from __future__ import annotations

from typing import Any

import numpy as np


def int_at_least(name: str, value: Any, minimum: int) -> int:
    """``value`` as an int if it is one (not a bool) and ``>= minimum``, else a ``ValueError`` naming it."""
    if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < minimum:
        allowed = {0: "a non-negative int", 1: "a positive int"}.get(minimum, f"an int >= {minimum}")
        raise ValueError(f"{name} must be {allowed}, got {value!r}")
    return int(value)
