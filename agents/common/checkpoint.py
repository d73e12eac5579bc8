"""One checkpoint format for every agent: config, modules, optimizers, step, RNG states, extras.

A checkpoint is one ``torch.save`` file written atomically (temporary file + rename), so an
interrupted save leaves the previous checkpoint intact. It holds tensors and plain Python values
only (RNG states as tensors), and loads with ``torch.load(weights_only=True)``: a file that needs
any other object is refused, naming the objects, and nothing in it runs. Checkpoints of format 1
(before RNG states were tensors) pickled NumPy arrays and, for MT-SAC, Gymnasium spaces; they load
with NumPy's array reconstruction allowed and every other object they hold read as an inert
:class:`LegacyObject` record. Loading also checks that the file was written by the expected agent,
and (when a config is given) by the same config, naming every mismatched key.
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

FORMAT_VERSION = 2
#: Formats this version reads: 1 pickled NumPy's RNG state (an array) and, for MT-SAC, spaces.
READABLE_FORMATS = (1, 2)

__all__ = [
    "CheckpointError",
    "LegacyObject",
    "load_checkpoint",
    "restore_rng_state",
    "rng_state",
    "save_checkpoint",
]


class CheckpointError(ValueError):
    """A missing, foreign, mismatched or unsafe checkpoint."""


class LegacyObject:
    """An object a format-1 checkpoint pickled (a Gymnasium space, a NumPy generator), read as data.

    ``name`` is the class or function the file named, ``args`` what it passed, ``state`` the state
    pickle would have set on it; none of that code runs. Agents rebuild what they need from it.
    """

    def __init__(self, name: str, args: tuple = (), state: Any = None) -> None:
        self.name, self.args, self.state = name, args, state

    def __setstate__(self, state: Any) -> None:
        self.state = state

    def __repr__(self) -> str:
        return f"LegacyObject({self.name!r})"


def _legacy_class(name: str) -> type:
    """A stand-in class for ``name``: pickle's NEWOBJ makes an inert :class:`LegacyObject` of it."""

    def new(cls: type, *args: Any) -> LegacyObject:
        record = object.__new__(cls)
        LegacyObject.__init__(record, name, args)
        return record

    return type(name.rsplit(".", 1)[-1], (LegacyObject,), {"__new__": new, "__init__": lambda self, *a: None})


def _legacy_function(name: str) -> Any:
    """A stand-in function for ``name``: pickle's REDUCE records the call instead of making it."""

    def call(*args: Any) -> LegacyObject:
        return LegacyObject(name, args)

    call.__name__ = call.__qualname__ = name.rsplit(".", 1)[-1]
    return call


def _numpy_array_globals() -> list[Any]:
    """The globals of a pickled NumPy array (and scalar), under NumPy 2's and NumPy 1's names."""
    try:
        from numpy._core import multiarray
    except ImportError:  # NumPy 1
        from numpy.core import multiarray

    allowed: list[Any] = [np.ndarray, np.dtype]
    allowed += [type(np.dtype(code)) for code in "?bBhHiIlLqQefdgFDG"]  # numpy.dtypes.*DType
    for module in ("numpy._core.multiarray", "numpy.core.multiarray"):
        allowed += [(multiarray._reconstruct, f"{module}._reconstruct"), (multiarray.scalar, f"{module}.scalar")]
    return allowed


#: What format-1 checkpoints pickled besides arrays: read as LegacyObject records, never run.
_LEGACY_CLASSES = (
    "gymnasium.spaces.box.Box",
    "gymnasium.spaces.dict.Dict",
    "gymnasium.spaces.discrete.Discrete",
    "gymnasium.spaces.multi_discrete.MultiDiscrete",
    "numpy.random._pcg64.PCG64",
    "numpy.random.bit_generator.SeedSequence",
)
_LEGACY_FUNCTIONS = (
    "numpy.random._pickle.__generator_ctor",
    "numpy.random._pickle.__bit_generator_ctor",
    "numpy.random.bit_generator.__pyx_unpickle_SeedSequence",
)


def _legacy_globals() -> list[Any]:
    """Everything a format-1 checkpoint may name, each mapped to something that runs no code of its."""
    from torch.torch_version import TorchVersion  # a str: torch.__version__ as pickled

    legacy: list[Any] = [TorchVersion, LegacyObject, *_numpy_array_globals()]
    legacy += [(_legacy_class(name), name) for name in _LEGACY_CLASSES]
    legacy += [(_legacy_function(name), name) for name in _LEGACY_FUNCTIONS]
    return legacy


def _legacy_names() -> set[str]:
    names = {"torch.torch_version.TorchVersion", "numpy.ndarray", "numpy.dtype", *_LEGACY_CLASSES, *_LEGACY_FUNCTIONS}
    names |= {f"numpy.dtypes.{type(np.dtype(c)).__name__}" for c in "?bBhHiIlLqQefdgFDG"}
    names |= {f"numpy.{m}.multiarray.{f}" for m in ("_core", "core") for f in ("_reconstruct", "scalar")}
    return names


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


def restore_rng_state(state: Mapping[str, Any]) -> None:
    """Restore what :func:`rng_state` saved (the tuple of NumPy's state in format-1 checkpoints too)."""
    import torch

    random.setstate(state["python"])
    numpy_state = state["numpy"]
    if isinstance(numpy_state, Mapping):
        numpy_state = {
            "bit_generator": numpy_state["bit_generator"],
            "state": {"key": np.asarray(numpy_state["key"]).astype(np.uint32), "pos": numpy_state["pos"]},
            "has_gauss": numpy_state["has_gauss"],
            "gauss": numpy_state["gauss"],
        }
    np.random.set_state(numpy_state)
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
    payload = _load_safely(path, map_location)
    if not isinstance(payload, dict) or "format" not in payload or "agent" not in payload:
        raise CheckpointError(f"{str(path)!r} is not a compenv agent checkpoint")
    if payload["format"] not in READABLE_FORMATS:
        raise CheckpointError(
            f"{str(path)!r} has checkpoint format {payload['format']!r}; this version reads formats "
            f"{', '.join(map(str, READABLE_FORMATS))}"
        )
    if payload["agent"] != agent:
        raise CheckpointError(f"{str(path)!r} is a checkpoint of agent {payload['agent']!r}, not of {agent!r}")
    if config is not None:
        mismatched = [k for k in config_diff(dict(config), payload["config"]) if k not in ignore_keys]
        if mismatched:
            details = ", ".join(mismatched)
            raise CheckpointError(f"{str(path)!r} was written with another config; mismatched keys: {details}")
    return payload


def _load_safely(path: Path, map_location: Any) -> Any:
    """``torch.load(weights_only=True)``; a format-1 file with the legacy globals only (see module doc).

    Refuses, naming them, a file that needs any other global: unpickling it could run code.
    """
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
        needed = set(torch.serialization.get_unsafe_globals_in_checkpoint(path))
    except Exception as err:
        raise CheckpointError(f"{str(path)!r} is not a readable checkpoint ({type(err).__name__}: {err})") from None
    unsafe = sorted(needed - _legacy_names())
    if unsafe:
        raise CheckpointError(
            f"{str(path)!r} was not loaded: it needs objects that no compenv checkpoint holds "
            f"({', '.join(unsafe)}), and unpickling them could run code. A checkpoint holds tensors and "
            "plain values; load only files you made"
        )
    try:
        with torch.serialization.safe_globals(_legacy_globals()):
            payload = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as err:
        raise CheckpointError(f"{str(path)!r} is not a readable checkpoint ({type(err).__name__}: {err})") from None
    if not isinstance(payload, dict) or payload.get("format") != 1:
        raise CheckpointError(
            f"{str(path)!r} was not loaded: it holds NumPy or Gymnasium objects, which only checkpoints "
            f"of format 1 may hold, and has format {payload.get('format') if isinstance(payload, dict) else None!r}"
        )
    return payload
