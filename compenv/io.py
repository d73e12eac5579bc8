"""Atomic file writes: a result file is either the old one or the whole new one, never half.

The one home of the file utilities that the suite and the agents share (``from compenv.io import
atomic_write_text``), figures written as PNG included (:func:`pyplot`, :func:`write_png`); they
are not among the suite's top-level names.
"""

from __future__ import annotations

import io
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any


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
