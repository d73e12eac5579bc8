"""Atomic file writes: a result file is either the old one or the whole new one, never half.

The one home of the file utilities that the suite and the agents share (``from compenv.io import
atomic_write_text``), figures written as PNG included (:func:`pyplot`, :func:`write_png`), and the
one guard of every command's output paths (:func:`check_output`); they are not among the suite's
top-level names.
"""

from __future__ import annotations

import fnmatch
import io
import os
import tempfile
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any


class OutputError(ValueError):
    """An output path a command may not write: a file where a folder goes, or files it did not write."""


def check_output(
    path: str | os.PathLike,
    *,
    folder: bool = True,
    marker: str | None = None,
    own: Iterable[str] = (),
    force: bool = False,
    option: str = "--out",
) -> Path:
    """Check an output path before any work starts, so that nothing is lost or overwritten.

    ``folder``: ``path`` is a folder the command writes into; its entries are the command's own when
    the folder holds ``marker`` (a file the command writes first) and their names match one of the
    ``own`` patterns (fnmatch); every entry of a folder without ``marker`` is someone else's. Such
    entries are refused, named, unless ``force``. A file output (``folder=False``) that exists is
    refused unless ``force``. Either way a path under a file, or in a folder that cannot be written,
    is refused. ``option`` names the option in the messages. Returns ``path`` as a :class:`Path`.
    """
    path = Path(path)
    kind = "folder" if folder else "file"
    if path.exists() and path.is_dir() != folder:
        found = "a folder" if path.is_dir() else "a file"
        raise OutputError(f"{option} {str(path)!r} is {found}; give a {kind} path")
    parent = path if folder else path.parent
    existing = parent
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise OutputError(f"{option} {str(path)!r} cannot be written: {str(existing)!r} is a file, not a folder")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise OutputError(f"{option} {str(path)!r} cannot be written: {str(existing)!r} is not writable")
    if force:
        return path
    if not folder:
        if path.exists():
            raise OutputError(f"{option} {str(path)!r} exists; pass --force to replace it, or choose another path")
        return path
    if not path.exists():
        return path
    patterns = tuple(own)
    ours = marker is not None and (path / marker).exists()
    foreign = sorted(
        e.name for e in path.iterdir() if not (ours and any(fnmatch.fnmatchcase(e.name, p) for p in patterns))
    )
    if foreign:
        shown = ", ".join(foreign[:6]) + (f" and {len(foreign) - 6} more" if len(foreign) > 6 else "")
        raise OutputError(
            f"{option} {str(path)!r} holds files this command did not write ({shown}); choose another {option} "
            "(a new or empty folder), or pass --force to write beside them (a file of the same name is replaced)"
        )
    return path


def _read_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


#: Read once at import (reading the umask means setting it for a moment, process-wide).
_UMASK = _read_umask()


def _umask_mode() -> int:
    return 0o666 & ~_UMASK


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file in the same folder and a rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.chmod(tmp, _umask_mode())  # mkstemp makes it private; a result file is not
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Text version of :func:`atomic_write_bytes` (UTF-8)."""
    return atomic_write_bytes(path, text.encode("utf-8"))


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """A temporary path beside ``path`` (same suffix) for a writer that needs a file name; renamed
    onto ``path`` when the block succeeds, removed when it fails."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    try:
        os.chmod(tmp, _umask_mode())
        yield Path(tmp)
        with open(tmp, "rb+") as f:  # the writer closed it: flush its data to disk before the rename
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        Path(tmp).unlink(missing_ok=True)


def pyplot() -> Any:
    """``matplotlib.pyplot`` on the file backend (Agg): figures are written, never shown.

    The one place that picks the backend; import pyplot through it before making a figure.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)  # force=False: never fails, whatever backend was chosen before
    import matplotlib.pyplot as plt

    return plt


def write_png(fig: Any, path: str | os.PathLike, dpi: int = 110, **savefig_kwargs: Any) -> Path:
    """Save ``fig`` as a PNG file at ``path`` atomically (see :func:`atomic_write_bytes`) and close it."""
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=dpi, **savefig_kwargs)
    pyplot().close(fig)
    return atomic_write_bytes(path, buffer.getvalue())
