"""One checkpoint format for every agent: config, modules, optimizers, step, RNG states, extras.

A checkpoint is one ``torch.save`` file written atomically (temporary file + rename), so an
interrupted save leaves the previous checkpoint intact. It holds tensors and plain Python values
only (RNG states as tensors), and loads with ``torch.load(weights_only=True)``: a file that needs
any other object is refused, naming the objects, and nothing in it runs. Loading also checks that
the file was written by the expected agent, and (when a config is given) by the same config, naming
every mismatched key. This module reads :data:`FORMAT_VERSION` only; a checkpoint of an older format
is brought up to date by ``AGENT migrate PATH`` (:mod:`agents.common.migrate`).
"""

from __future__ import annotations

import os
import pickle
import random
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

import compenv
from agents.common.config import config_diff
from compenv.io import atomic_path

#: The checkpoint layout this version writes and reads (:mod:`agents.common.migrate` lists the older ones).
FORMAT_VERSION = 3

__all__ = [
    "FORMAT_VERSION",
    "CheckpointError",
    "load_checkpoint",
    "restore_rng_state",
    "rng_state",
    "seed_rngs",
    "save_checkpoint",
]

#: Where the globals of a checkpoint of format 1 (NumPy arrays and generators, Gymnasium spaces) live.
_OLDER_FORMAT_GLOBALS = ("numpy.", "gymnasium.", "torch.torch_version.")


class CheckpointError(ValueError):
    """A missing, foreign, mismatched, unsafe or older-format checkpoint."""


def migrate_hint(agent: str, path: str | os.PathLike) -> str:
    """The sentence that tells how to bring ``path`` (of ``agent``) up to date."""
    return f"run `{agent} migrate {path}` to bring it to the current layout (it keeps a backup of each file)"


def rng_state() -> dict[str, Any]:
    """The state of Python's, NumPy's and torch's global generators (CUDA's too, when present).

    Plain values and tensors only, so that the checkpoint loads with ``weights_only=True``:
    NumPy's Mersenne Twister key is stored as an int64 tensor, not as a pickled array.
    """
    import torch

    version, internal, gauss = random.getstate()
    numpy_state = np.random.get_state(legacy=False)
    state = {
        "python": (version, tuple(internal), gauss),
        "numpy": {
            "bit_generator": numpy_state["bit_generator"],
            "key": torch.from_numpy(numpy_state["state"]["key"].astype(np.int64)),
            "pos": int(numpy_state["state"]["pos"]),
            "has_gauss": int(numpy_state["has_gauss"]),
            "gauss": float(numpy_state["gauss"]),
        },
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def seed_rngs(seed: int) -> None:
    """Seed the generators that :func:`rng_state` saves (Python's, NumPy's global one and torch's), so
    that a run is repeated by its seed whatever drew from them before."""
    import torch

    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def restore_rng_state(state: Mapping[str, Any]) -> None:
    """Restore what :func:`rng_state` saved."""
    import torch

    random.setstate(state["python"])
    numpy_state = state["numpy"]
    np.random.set_state(
        {
            "bit_generator": numpy_state["bit_generator"],
            "state": {"key": np.asarray(numpy_state["key"]).astype(np.uint32), "pos": numpy_state["pos"]},
            "has_gauss": numpy_state["has_gauss"],
            "gauss": numpy_state["gauss"],
        }
    )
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
        "versions": {"compenv": compenv.__version__, "torch": str(torch.__version__)},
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

    path = Path(path)
    if path.is_dir():
        raise CheckpointError(
            f"checkpoint {str(path)!r} is a folder; give the checkpoint file (or use the run folder API)"
        )
    if not path.exists():
        raise CheckpointError(f"checkpoint {str(path)!r} does not exist")
    payload = _load_safely(path, map_location, agent)
    if not isinstance(payload, dict) or "format" not in payload or "agent" not in payload:
        raise CheckpointError(f"{str(path)!r} is not a compenv agent checkpoint")
    found = payload["format"]
    if found != FORMAT_VERSION:
        if isinstance(found, int) and found < FORMAT_VERSION:
            raise CheckpointError(
                f"{str(path)!r} has checkpoint format {found}, an older layout than this version's "
                f"{FORMAT_VERSION}: {migrate_hint(payload['agent'], path)}"
            )
        raise CheckpointError(
            f"{str(path)!r} has checkpoint format {found!r}; this version reads format {FORMAT_VERSION} "
            "(a file of a newer version?)"
        )
    if payload["agent"] != agent:
        raise CheckpointError(f"{str(path)!r} is a checkpoint of agent {payload['agent']!r}, not of {agent!r}")
    if config is not None:
        mismatched = [k for k in config_diff(dict(config), payload["config"]) if k not in ignore_keys]
        if mismatched:
            details = ", ".join(mismatched)
            raise CheckpointError(f"{str(path)!r} was written with another config; mismatched keys: {details}")
    return payload


def _load_safely(path: Path, map_location: Any, agent: str) -> Any:
    """``torch.load(weights_only=True)``. A file that needs other globals is refused, naming them
    (unpickling it could run code); one of an older format's NumPy and Gymnasium objects only is named
    as such, with the command that migrates it."""
    import zipfile

    import torch

    if not zipfile.is_zipfile(path):
        raise CheckpointError(
            f"{str(path)!r} is not a readable checkpoint: not the zip archive torch.save writes "
            "(a truncated file, or a file of another kind)"
        )
    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError:
        pass  # needs globals beyond tensors: see which, without unpickling anything
    except Exception as err:  # a truncated or foreign file: say which
        raise CheckpointError(f"{str(path)!r} is not a readable checkpoint ({type(err).__name__}: {err})") from None
    try:
        needed = sorted(torch.serialization.get_unsafe_globals_in_checkpoint(path))
    except Exception as err:
        raise CheckpointError(f"{str(path)!r} is not a readable checkpoint ({type(err).__name__}: {err})") from None
    if needed and all(name.startswith(_OLDER_FORMAT_GLOBALS) for name in needed):
        raise CheckpointError(
            f"{str(path)!r} holds NumPy or Gymnasium objects ({', '.join(needed)}), as checkpoints of format 1 "
            f"did: {migrate_hint(agent, path)}"
        )
    unsafe = [name for name in needed if not name.startswith(_OLDER_FORMAT_GLOBALS)]
    raise CheckpointError(
        f"{str(path)!r} was not loaded: it needs objects that no compenv checkpoint holds "
        f"({', '.join(unsafe)}), and unpickling them could run code. A checkpoint holds tensors and "
        "plain values; load only files you made"
    )
