"""Gymnasium spaces as plain data (tensors, strings, numbers), so that a checkpoint holds no pickled object.

A checkpoint records the policy's observation and action spaces to rebuild it without an env;
:func:`space_to_data` writes them in a form ``torch.load(weights_only=True)`` reads, and
:func:`space_from_data` rebuilds them.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from gymnasium import spaces

from agents.common.checkpoint import CheckpointError

__all__ = ["space_from_data", "space_to_data"]

ALLOWED = "Box, Discrete, MultiDiscrete, Dict"


def space_to_data(space: spaces.Space) -> dict[str, Any]:
    """``space`` (a Box, Discrete, MultiDiscrete or Dict of them) as a dict of tensors and plain values."""
    if isinstance(space, spaces.Box):
        return {
            "type": "box",
            "low": torch.from_numpy(np.array(space.low)),
            "high": torch.from_numpy(np.array(space.high)),
            "dtype": np.dtype(space.dtype).name,
        }
    if isinstance(space, spaces.MultiDiscrete):
        return {
            "type": "multi_discrete",
            "nvec": torch.from_numpy(np.array(space.nvec, dtype=np.int64)),
            "start": torch.from_numpy(np.array(space.start, dtype=np.int64)),
            "dtype": np.dtype(space.dtype).name,
        }
    if isinstance(space, spaces.Discrete):
        return {"type": "discrete", "n": int(space.n), "start": int(space.start)}
    if isinstance(space, spaces.Dict):
        return {"type": "dict", "spaces": {key: space_to_data(sub) for key, sub in space.spaces.items()}}
    raise TypeError(f"cannot record a space of type {type(space).__name__}; allowed: {ALLOWED}")


def space_from_data(data: Any) -> spaces.Space:
    """The space :func:`space_to_data` recorded."""
    kind = data.get("type") if isinstance(data, dict) else None
    if kind == "box":
        dtype = np.dtype(data["dtype"])
        return spaces.Box(np.asarray(data["low"], dtype), np.asarray(data["high"], dtype), dtype=dtype)
    if kind == "multi_discrete":
        start = np.asarray(data["start"])
        return spaces.MultiDiscrete(np.asarray(data["nvec"]), dtype=np.dtype(data["dtype"]), start=start)
    if kind == "discrete":
        return spaces.Discrete(int(data["n"]), start=int(data["start"]))
    if kind == "dict":
        return spaces.Dict({key: space_from_data(sub) for key, sub in data["spaces"].items()})
    raise CheckpointError(f"the checkpoint's space record {data!r} is none of {ALLOWED}")
