"""Learning curves from a run's metrics, as PNG files."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from compenv.io import pyplot, write_png

__all__ = ["plot_curves"]


def plot_curves(
    rows: Sequence[Mapping[str, Any]],
    path: str | os.PathLike,
    keys: Sequence[str] | None = None,
    title: str = "",
    smooth: int = 1,
) -> Path:
    """One panel per key (default: every key but ``step``), value against step, written as PNG.

    Keys that no row holds are left out (a run logs only the terms its switches turn on). A step
    logged twice for a key draws the later value only, so the curve never doubles back on itself.
    ``smooth`` > 1 overlays a moving average of that many points over the raw curve.
    """
    import numpy as np

    plt = pyplot()

    if keys is None:
        keys = sorted({k for r in rows for k in r} - {"step"})
    keys = [k for k in keys if any(k in r for r in rows)]
    if not keys:
        raise ValueError("no metrics to plot")
    cols = min(3, len(keys))
    n_rows = (len(keys) + cols - 1) // cols
    fig, axes = plt.subplots(n_rows, cols, figsize=(4.2 * cols, 2.8 * n_rows), squeeze=False)
    for ax, key in zip(axes.flat, keys, strict=False):
        # one point per step, the last row's (a file may log a step twice), in step order
        by_step = {r["step"]: r[key] for r in rows if r.get(key) is not None}
        points = sorted(by_step.items())
        if points:
            steps, values = map(np.asarray, zip(*points, strict=True))
            ax.plot(steps, values, lw=0.8, alpha=0.4 if smooth > 1 else 1.0)
            if smooth > 1 and len(values) >= smooth:
                kernel = np.ones(smooth) / smooth
                ax.plot(steps[smooth - 1 :], np.convolve(values, kernel, mode="valid"), lw=1.4)
        ax.set_title(key, fontsize=9)
        ax.set_xlabel("step", fontsize=8)
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[len(keys) :]:
        ax.set_visible(False)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return write_png(fig, path, dpi=110)
