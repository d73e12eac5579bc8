"""Run folders and checkpoints of older layouts brought up to the current one (``wm3c migrate``, ``mtsac migrate``).

The loaders (:meth:`agents.common.RunDir.open`, :func:`agents.common.load_checkpoint`) read only the
current layout and name the command for an older one; this module is the one place that knows the
older layouts. Each layout carries its version:

- a run folder: ``run.json``'s ``"format"`` (:data:`RUN_FORMAT`); a ``run.json`` without one is of
  format 1, whose ``config.yaml`` (and other files) may be of the agent's older config layout;
- a checkpoint: its ``"format"`` (:data:`agents.common.checkpoint.FORMAT_VERSION`). Format 1 pickled
  NumPy's RNG state and, for MT-SAC, Gymnasium spaces: it is read here with NumPy's array
  reconstruction allowed and every other object it holds read as an inert :class:`LegacyObject`
  record (nothing in it runs; a file that needs anything else is refused). Format 2 holds tensors and
  plain values, its config possibly of the agent's older layout. Format 3 holds the agent's current
  config.

What is agent-specific (how an older config, checkpoint extras or summary files become current) an
agent gives as an :class:`AgentMigration`. A migration rewrites each file atomically after copying
the original to ``NAME.bak`` (an existing backup is not overwritten without ``force``); ``run.json``
is written last, so an interrupted migration reruns.
"""

from __future__ import annotations

import dataclasses
import json
import os
import pickle
import shutil
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from agents.common.checkpoint import FORMAT_VERSION, CheckpointError
from agents.common.run import RUN_FORMAT, RunDirError
from compenv.io import atomic_path, atomic_write_bytes

__all__ = [
    "AgentMigration",
    "LegacyObject",
    "MigrationError",
    "Rewrite",
    "add_migrate_parser",
    "migrate_command",
    "migrate_paths",
    "plan_migration",
    "read_checkpoint",
    "upgrade_checkpoint",
]

BACKUP_SUFFIX = ".bak"


class MigrationError(ValueError):
    """A path that cannot be migrated as asked (not a run or checkpoint, another agent's, a backup in the way)."""


def _same(value: Any) -> Any:
    return value


def _no_files(folder: Path, config: Mapping[str, Any]) -> dict[str, bytes]:
    return {}


@dataclasses.dataclass(frozen=True)
class AgentMigration:
    """What an agent's older layouts need: ``config`` maps a saved config (of any older layout) to the
    current one and leaves a current one as it is; ``extra`` does so for a format-1 checkpoint's
    ``extra`` (objects read as :class:`LegacyObject`); ``files`` returns the new bytes of any other
    file of a run folder (by name) that must change, given the folder and its current config."""

    agent: str
    config: Callable[[Mapping[str, Any]], dict[str, Any]]
    extra: Callable[[dict[str, Any]], dict[str, Any]] = _same
    files: Callable[[Path, Mapping[str, Any]], dict[str, bytes]] = _no_files

    @property
    def command(self) -> str:
        return f"{self.agent} migrate"


@dataclasses.dataclass
class Rewrite:
    """One file a migration replaces: its path, why, and its new content."""

    path: Path
    reason: str
    data: bytes


# ----------------------------------------------------------------------------- format-1 checkpoints
class LegacyObject:
    """An object a format-1 checkpoint pickled (a Gymnasium space, a NumPy generator), read as data.

    ``name`` is the class or function the file named, ``args`` what it passed, ``state`` the state
    pickle would have set on it; none of that code runs. An agent's ``extra`` migration rebuilds what
    it needs from it.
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


_DTYPE_CODES = "?bBhHiIlLqQefdgFDG"


def _numpy_array_globals() -> list[Any]:
    """The globals of a pickled NumPy array (and scalar), under NumPy 2's and NumPy 1's names."""
    try:
        from numpy._core import multiarray
    except ImportError:  # NumPy 1
        from numpy.core import multiarray

    allowed: list[Any] = [np.ndarray, np.dtype]
    allowed += [type(np.dtype(code)) for code in _DTYPE_CODES]  # numpy.dtypes.*DType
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
    names |= {f"numpy.dtypes.{type(np.dtype(c)).__name__}" for c in _DTYPE_CODES}
    names |= {f"numpy.{m}.multiarray.{f}" for m in ("_core", "core") for f in ("_reconstruct", "scalar")}
    return names


def read_checkpoint(path: str | os.PathLike) -> dict[str, Any]:
    """A checkpoint of any format as written (``torch.load(weights_only=True)``; a format-1 file with the
    legacy globals only, see the module doc). Refuses, naming them, a file that needs any other global."""
    import zipfile

    import torch

    path = Path(path)
    if not zipfile.is_zipfile(path):
        raise CheckpointError(f"{str(path)!r} is not a readable checkpoint: not the zip archive torch.save writes")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError:
        pass  # needs globals beyond tensors: see which, without unpickling anything
    except Exception as err:
        raise CheckpointError(f"{str(path)!r} is not a readable checkpoint ({type(err).__name__}: {err})") from None
    needed = set(torch.serialization.get_unsafe_globals_in_checkpoint(path))
    unsafe = sorted(needed - _legacy_names())
    if unsafe:
        raise CheckpointError(
            f"{str(path)!r} was not loaded: it needs objects that no compenv checkpoint holds "
            f"({', '.join(unsafe)}), and unpickling them could run code. A checkpoint holds tensors and "
            "plain values; load only files you made"
        )
    with torch.serialization.safe_globals(_legacy_globals()):
        payload = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(payload, dict) or payload.get("format") != 1:
        found = payload.get("format") if isinstance(payload, dict) else None
        raise CheckpointError(
            f"{str(path)!r} was not loaded: it holds NumPy or Gymnasium objects, which only checkpoints "
            f"of format 1 may hold, and has format {found!r}"
        )
    return payload


def _numpy_rng(state: Any) -> dict[str, Any]:
    """NumPy's global RNG state as format 2 stores it, from format 1's tuple (``np.random.get_state()``)."""
    import torch

    if isinstance(state, Mapping):
        return dict(state)
    name, key, pos, has_gauss, gauss = state
    key = torch.from_numpy(np.asarray(key).astype(np.int64))
    return {"bit_generator": name, "key": key, "pos": int(pos), "has_gauss": int(has_gauss), "gauss": float(gauss)}


def upgrade_checkpoint(payload: Mapping[str, Any], migration: AgentMigration) -> dict[str, Any]:
    """A checkpoint payload of any format as the current format holds it (a new dict)."""
    out = dict(payload)
    if out.get("format") == 1:
        rng = dict(out.get("rng", {}))
        if "numpy" in rng:
            rng["numpy"] = _numpy_rng(rng["numpy"])
        if "python" in rng:
            version, internal, gauss = rng["python"]
            rng["python"] = (version, tuple(internal), gauss)
        out["rng"] = rng
        out["extra"] = migration.extra(dict(out.get("extra", {})))
        out["versions"] = {k: str(v) for k, v in dict(out.get("versions", {})).items()}
    out["config"] = migration.config(out.get("config", {}))
    out["format"] = FORMAT_VERSION
    return out


def _checkpoint_bytes(payload: Mapping[str, Any]) -> bytes:
    import io

    import torch

    buffer = io.BytesIO()
    torch.save(dict(payload), buffer)
    return buffer.getvalue()


# ----------------------------------------------------------------------------- planning and writing
def _plan_checkpoint(path: Path, migration: AgentMigration) -> list[Rewrite]:
    payload = read_checkpoint(path)
    if not isinstance(payload, dict) or "format" not in payload or "agent" not in payload:
        raise MigrationError(f"{str(path)!r} is not a compenv agent checkpoint")
    found = payload["format"]
    if not isinstance(found, int) or found > FORMAT_VERSION:
        raise MigrationError(
            f"{str(path)!r} has checkpoint format {found!r}, newer than this version's {FORMAT_VERSION}"
        )
    if payload["agent"] != migration.agent:
        raise MigrationError(
            f"{str(path)!r} is a checkpoint of agent {payload['agent']!r}: run `{payload['agent']} migrate {path}`"
        )
    new = upgrade_checkpoint(payload, migration)
    if found == FORMAT_VERSION and new["config"] == payload["config"]:
        return []
    reason = f"checkpoint format {found} -> {FORMAT_VERSION}"
    if new["config"] != payload["config"]:
        reason += ", config to the current layout"
    return [Rewrite(path, reason, _checkpoint_bytes(new))]


def _plan_folder(folder: Path, migration: AgentMigration) -> list[Rewrite]:
    info_path, config_path = folder / "run.json", folder / "config.yaml"
    if not info_path.exists():
        raise MigrationError(f"{str(folder)!r} is not a run folder (no run.json) and not a checkpoint file")
    info = json.loads(info_path.read_text())
    agent = info.get("agent")
    if agent != migration.agent:
        raise MigrationError(f"{str(folder)!r} is a run of agent {agent!r}: run `{agent} migrate {folder}`")
    found = info.get("format", 1)
    if not isinstance(found, int) or found > RUN_FORMAT:
        raise MigrationError(f"{str(folder)!r} has run format {found!r}, newer than this version's {RUN_FORMAT}")
    out: list[Rewrite] = []
    saved = (yaml.safe_load(config_path.read_text()) or {}) if config_path.exists() else {}
    config = migration.config(saved)
    if config_path.exists() and config != saved:
        text = yaml.safe_dump(config, sort_keys=False)
        out.append(Rewrite(config_path, "config to the current layout", text.encode()))
    for name, data in migration.files(folder, config).items():
        out.append(Rewrite(folder / name, f"{name} to the current layout", data))
    for checkpoint in sorted(folder.rglob("*.pt")):
        out += _plan_checkpoint(checkpoint, migration)
    if found < RUN_FORMAT:  # run.json last: the folder's marker
        text = json.dumps({**info, "format": RUN_FORMAT}, indent=2) + "\n"
        out.append(Rewrite(info_path, f"run format {found} -> {RUN_FORMAT}", text.encode()))
    return out


def plan_migration(path: str | os.PathLike, migration: AgentMigration) -> list[Rewrite]:
    """The files a migration of ``path`` (a run folder or a checkpoint file) rewrites; empty when current."""
    path = Path(path)
    if not path.exists():
        raise MigrationError(f"{str(path)!r} does not exist")
    try:
        return _plan_folder(path, migration) if path.is_dir() else _plan_checkpoint(path, migration)
    except (CheckpointError, RunDirError, yaml.YAMLError, json.JSONDecodeError) as err:
        raise MigrationError(f"{str(path)!r} cannot be migrated: {err}") from None


def _backup(path: Path) -> Path:
    return path.with_name(path.name + BACKUP_SUFFIX)


def apply_rewrites(rewrites: Iterable[Rewrite], force: bool = False) -> None:
    """Write ``rewrites`` in order, each original first copied to ``NAME.bak``; an existing backup is
    refused (before anything is written) unless ``force``."""
    rewrites = list(rewrites)
    taken = [str(_backup(r.path)) for r in rewrites if _backup(r.path).exists()]
    if taken and not force:
        raise MigrationError(
            f"backups from an earlier migration are in the way: {', '.join(taken)}; move them away or pass --force "
            "to replace them"
        )
    for rewrite in rewrites:
        with atomic_path(_backup(rewrite.path)) as tmp:
            shutil.copyfile(rewrite.path, tmp)
        atomic_write_bytes(rewrite.path, rewrite.data)


def migrate_paths(
    paths: Iterable[str | os.PathLike],
    migration: AgentMigration,
    *,
    dry_run: bool = False,
    force: bool = False,
    echo: Callable[[str], None] = print,
) -> list[Rewrite]:
    """Migrate each run folder or checkpoint of ``paths`` (every path is checked before any is written),
    saying what changes; with ``dry_run`` only say it. Returns the rewrites."""
    planned = [(Path(p), plan_migration(p, migration)) for p in paths]
    done = [r for _, rewrites in planned for r in rewrites]
    if not dry_run:
        apply_rewrites(done, force=force)
    for path, rewrites in planned:
        if not rewrites:
            echo(f"{path}: up to date")
        for r in rewrites:
            kept = f"original {'to be ' if dry_run else ''}kept as {_backup(r.path).name}"
            echo(f"{'would rewrite' if dry_run else 'rewrote'} {r.path}: {r.reason} ({kept})")
    return done


def add_migrate_parser(sub: Any, agent: str) -> None:
    """The ``AGENT migrate PATH... [--dry-run] [--force]`` subcommand of an agent's command line."""
    p = sub.add_parser(
        "migrate",
        help="bring run folders and checkpoints of older layouts to the current one (keeps NAME.bak backups)",
    )
    p.add_argument("paths", nargs="+", metavar="PATH", help=f"`{agent}` run folders or checkpoint files")
    p.add_argument("--dry-run", action="store_true", help="list what would be rewritten; write nothing")
    p.add_argument("--force", action="store_true", help="replace backups an earlier migration left")


def migrate_command(args: Any, migration: AgentMigration) -> int:
    """Run the ``migrate`` subcommand's parsed ``args``: 0 when done, 2 (with the reason) when refused."""
    import sys

    try:
        migrate_paths(args.paths, migration, dry_run=args.dry_run, force=args.force)
    except MigrationError as err:
        print(f"{migration.command}: error: {err}", file=sys.stderr)
        return 2
    return 0
