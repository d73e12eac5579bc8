"""One checkpoint format for every agent: config, modules, optimizers, step, RNG states, extras.

A checkpoint is one ``torch.save`` file written atomically (temporary file + rename), so an
interrupted save leaves the previous checkpoint intact. Loading checks that the file exists, was
written by the expected agent, and (when a config is given) by the same config, naming every
mismatched key.
"""

from __future__ import annotations

import os
import random
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

import compenv
from agents.common.config import config_diff
from compenv.io import atomic_path

FORMAT_VERSION = 1

__all__ = ["CheckpointError", "load_checkpoint", "restore_rng_state", "rng_state", "save_checkpoint"]


class CheckpointError(ValueError):
    """A missing, foreign or mismatched checkpoint."""


def rng_state() -> dict[str, Any]:
    """The state of Python's, NumPy's and torch's global generators (CUDA's too, when present)."""
    import torch

    state = {"python": random.getstate(), "numpy": np.random.get_state(), "torch": torch.get_rng_state()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def restore_rng_state(state: Mapping[str, Any]) -> None:
    """Restore what :func:`rng_state` saved."""
    import torch

    random.setstate(state["python"])
    np.random.set_state(state["numpy"])
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def save_checkpoint(
    path: str | os.PathLike,
    *,
    agent: str,
    config: Mapping[str, Any],
    step: int,
    modules: Mapping[str, Any] | None = None,
    optimizers: Mapping[str, Any] | None = None,
    extra: Mapping[str, Any] | None = None,
) -> Path:
    """Write a checkpoint of ``modules`` and ``optimizers`` (anything with ``state_dict``) atomically."""
    import torch

    payload = {
        "format": FORMAT_VERSION,
        "agent": agent,
        "config": dict(config),
        "step": int(step),
        "modules": {name: m.state_dict() for name, m in (modules or {}).items()},
        "optimizers": {name: o.state_dict() for name, o in (optimizers or {}).items()},
        "rng": rng_state(),
        "extra": dict(extra or {}),
        "versions": {"compenv": compenv.__version__, "torch": torch.__version__},
    }
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)
    return Path(path)


def load_checkpoint(
    path: str | os.PathLike,
    *,
    agent: str,
    config: Mapping[str, Any] | None = None,
    ignore_keys: tuple[str, ...] = (),
    map_location: Any = "cpu",
) -> dict[str, Any]:
    """Read a checkpoint written by :func:`save_checkpoint` for ``agent``.

    With ``config``, the checkpoint's config must equal it except for the dotted ``ignore_keys``
    (e.g. ``("steps",)`` for a run that is resumed with a longer budget).
    """
    import torch

    path = Path(path)
    if path.is_dir():
        raise CheckpointError(
            f"checkpoint {str(path)!r} is a folder; give the checkpoint file (or use the run folder API)"
        )
    if not path.exists():
        raise CheckpointError(f"checkpoint {str(path)!r} does not exist")
    try:
        payload = torch.load(path, map_location=map_location, weights_only=False)
    except Exception as err:  # a truncated or foreign file: say which
        raise CheckpointError(f"{str(path)!r} is not a readable checkpoint ({type(err).__name__}: {err})") from None
    if not isinstance(payload, dict) or "format" not in payload or "agent" not in payload:
        raise CheckpointError(f"{str(path)!r} is not a compenv agent checkpoint")
    if payload["format"] != FORMAT_VERSION:
        raise CheckpointError(
            f"{str(path)!r} has checkpoint format {payload['format']!r}; this version reads format {FORMAT_VERSION}"
        )
    if payload["agent"] != agent:
        raise CheckpointError(f"{str(path)!r} is a checkpoint of agent {payload['agent']!r}, not of {agent!r}")
    if config is not None:
        mismatched = [k for k in config_diff(dict(config), payload["config"]) if k not in ignore_keys]
        if mismatched:
            details = ", ".join(mismatched)
            raise CheckpointError(f"{str(path)!r} was written with another config; mismatched keys: {details}")
    return payload
