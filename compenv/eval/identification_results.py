"""The results of the identification metrics: :class:`BlockR2` and :class:`ImaginationR2`.

Each holds its ``R^2`` matrix with the regressor's settings, prints as a markdown table, saves to and
loads from JSON, and draws itself as a PNG.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from compenv.eval.tables import markdown_table
from compenv.io import atomic_write_text, pyplot, write_png

__all__ = ["BlockR2", "ImaginationR2"]


def _format_table(corner: str, rows: Sequence[str], columns: Sequence[str], values: np.ndarray) -> str:
    body = [[r, *(f"{v:.3f}" for v in row)] for r, row in zip(rows, values, strict=True)]
    return markdown_table([corner, *columns], body, aligned=True)


def _save_png(fig: Any, path: str | os.PathLike) -> Path:
    return write_png(fig, path, dpi=120, bbox_inches="tight")


def _figure(width: float, height: float):
    return pyplot().subplots(figsize=(width, height))


@dataclass(frozen=True, eq=False, kw_only=True)
class _Result:
    """What both results hold: the R^2 matrix and its blocks, and the regressor's search and fit settings."""

    KIND = ""

    matrix: np.ndarray
    estimated: tuple[str, ...]
    true: tuple[str, ...]
    fit_size: int
    cv: int
    alphas: tuple[float, ...]
    gamma_scales: tuple[float, ...]
    seed: int
    best_params: dict[str, dict[str, float]] = field(default_factory=dict)
    label: str = ""

    def to_dict(self) -> dict[str, Any]:
        """The result as JSON-serializable values."""
        out = {"kind": self.KIND}
        for f in self.__dataclass_fields__:
            value = getattr(self, f)
            out[f] = value.tolist() if isinstance(value, np.ndarray) else value
        return json.loads(json.dumps(out))  # tuples -> lists, and a check that it serializes

    def save_json(self, path: str | os.PathLike) -> Path:
        """Write the result as JSON, atomically (the file is the old one or the whole new one)."""
        return atomic_write_text(path, json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]):
        """The result back from :meth:`to_dict`'s output."""
        if data.get("kind") != cls.KIND:
            raise ValueError(f"not a {cls.KIND} result: kind is {data.get('kind')!r}")
        fields = cls.__dataclass_fields__
        unknown = sorted(set(data) - set(fields) - {"kind"})
        if unknown:
            raise ValueError(f"unknown keys {unknown} in a {cls.KIND} result; allowed: {', '.join(fields)}")
        values = dict(data)
        values.pop("kind")
        values["matrix"] = np.asarray(values["matrix"], dtype=np.float64)
        for key, f in fields.items():
            if key in values and isinstance(values[key], list) and "tuple" in str(f.type):
                values[key] = tuple(values[key])
        return cls(**values)

    @classmethod
    def load_json(cls, path: str | os.PathLike):
        """The result saved by :meth:`save_json`."""
        return cls.from_dict(json.loads(Path(path).read_text()))

    @property
    def _label_suffix(self) -> str:
        """`` (label)`` for titles, or nothing without a label."""
        return f" ({self.label})" if self.label else ""

    def __str__(self) -> str:
        return self.table()

    def table(self) -> str:  # pragma: no cover - overridden
        raise NotImplementedError


@dataclass(frozen=True, eq=False, kw_only=True)
class BlockR2(_Result):
    """The result of :func:`block_r2`.

    ``matrix[i, j]`` is the held-out R^2 of predicting true block ``true[j]`` from estimated block
    ``estimated[i]``; ``best_params["est->true"]`` the chosen ``alpha`` and ``gamma`` and their cross-validated R^2
    (``cv_r2``).
    """

    KIND = "block_r2"

    n_samples: int
    eval_size: int
    #: whether fit/eval sets and CV folds kept groups (episodes) whole
    grouped: bool = False

    def _square(self) -> None:
        if len(self.estimated) != len(self.true):
            raise ValueError(
                f"diagonal needs as many estimated as true blocks, got {len(self.estimated)} and {len(self.true)}"
            )

    @property
    def diagonal(self) -> np.ndarray:
        """R^2 of each estimated block for the true block at the same position."""
        self._square()
        return np.diag(self.matrix).copy()

    @property
    def off_diagonal(self) -> np.ndarray:
        """Every R^2 off the diagonal."""
        self._square()
        return self.matrix[~np.eye(len(self.true), dtype=bool)]

    @property
    def diagonal_mean(self) -> float:
        return float(self.diagonal.mean())

    @property
    def off_diagonal_max(self) -> float:
        return float(self.off_diagonal.max()) if self.off_diagonal.size else float("nan")

    @property
    def off_diagonal_mean(self) -> float:
        return float(self.off_diagonal.mean()) if self.off_diagonal.size else float("nan")

    def r2(self, estimated: str, true: str) -> float:
        """The R^2 of predicting ``true`` from ``estimated``."""
        for name, names, what in ((estimated, self.estimated, "estimated"), (true, self.true, "true")):
            if name not in names:
                raise KeyError(f"unknown {what} block {name!r}; known: {', '.join(names)}")
        return float(self.matrix[self.estimated.index(estimated), self.true.index(true)])

    def table(self) -> str:
        """The matrix as a text table: rows estimated blocks, columns true blocks, then the sizes."""
        head = f"block R^2{self._label_suffix}: rows estimated, columns true"
        sizes = f"fit {self.fit_size}, eval {self.eval_size} of {self.n_samples} samples, {self.cv}-fold CV"
        sizes += ", split by episode" if self.grouped else ", split by sample"
        summary = ""
        if len(self.estimated) == len(self.true) and len(self.true) > 1:
            summary = f"\ndiagonal mean {self.diagonal_mean:.3f}, off-diagonal max {self.off_diagonal_max:.3f}"
        table = _format_table("est \\ true", self.estimated, self.true, self.matrix)
        return f"{head}\n{table}\n{sizes}{summary}"

    def plot(self, path: str | os.PathLike | None = None, title: str | None = None):
        """A heatmap of the matrix (values annotated); written as PNG to ``path`` when given, else the figure."""
        fig, ax = _figure(1.2 + 1.0 * len(self.true), 1.0 + 0.9 * len(self.estimated))
        image = ax.imshow(np.clip(self.matrix, 0, 1), vmin=0, vmax=1, cmap="viridis")
        ax.set_xticks(range(len(self.true)), self.true)
        ax.set_yticks(range(len(self.estimated)), self.estimated)
        ax.set_xlabel("true block")
        ax.set_ylabel("estimated block")
        for (i, j), value in np.ndenumerate(self.matrix):
            ax.text(j, i, f"{value:.2f}", ha="center", va="center", color="white" if value < 0.6 else "black")
        ax.set_title(title or f"block $R^2${self._label_suffix}")
        fig.colorbar(image, ax=ax, fraction=0.046, pad=0.04)
        return _save_png(fig, path) if path is not None else fig


@dataclass(frozen=True, eq=False, kw_only=True)
class ImaginationR2(_Result):
    """The result of :func:`imagination_r2`: ``matrix[i, h]`` is the R^2 of pair ``i`` at horizon step ``h``."""

    KIND = "imagination_r2"

    horizon: int
    episodes: int
    n_fit_samples: int

    @property
    def mean(self) -> np.ndarray:
        """The R^2 averaged over the blocks, per horizon step."""
        return self.matrix.mean(axis=0)

    def table(self) -> str:
        """Rows are (estimated -> true) pairs, columns horizon steps (1 = first imagined step)."""
        rows = [f"{e}->{t}" for e, t in zip(self.estimated, self.true, strict=True)]
        head = f"imagination R^2{self._label_suffix} per horizon step"
        sizes = (
            f"regressor fit on {self.fit_size} of {self.n_fit_samples} samples, {self.cv}-fold CV; "
            f"{self.episodes} episodes"
        )
        columns = [str(h + 1) for h in range(self.horizon)]
        table = _format_table("block \\ step", rows, columns, self.matrix)
        return f"{head}\n{table}\n{sizes}"

    def plot(self, path: str | os.PathLike | None = None, title: str | None = None):
        """R^2 against horizon step, one line per block; PNG to ``path`` when given, else the figure."""
        fig, ax = _figure(5.0, 3.2)
        steps = np.arange(1, self.horizon + 1)
        for (est, true), row in zip(zip(self.estimated, self.true, strict=True), self.matrix, strict=True):
            ax.plot(steps, row, marker="o", markersize=3, label=f"{est}->{true}")
        ax.set_xlabel("imagination step")
        ax.set_ylabel("$R^2$")
        ax.set_ylim(min(0.0, float(self.matrix.min())), 1.02)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        ax.set_title(title or f"imagination $R^2${self._label_suffix}")
        return _save_png(fig, path) if path is not None else fig
