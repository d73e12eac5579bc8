"""The protocol's statistics: interval formulas, the IQM and the stratified bootstrap (rliable's conventions).

Every function here works on plain arrays; :mod:`compenv.eval.report` and
:mod:`compenv.eval.compare` apply them to a report's episode scores. Conventions follow rliable
(Agarwal et al., 2021): 95% percentile intervals, the IQM as the 25% trimmed mean of the runs x
tasks matrix (``rliable/metrics.py`` ``aggregate_iqm``), and a bootstrap stratified by task
(``rliable/library.py`` ``StratifiedBootstrap``), here extended to resample episodes within each
drawn run. Generators are fixed (``salt`` and the task's name), so every number is reproducible.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

N_BOOTSTRAP = 2000
#: The normal quantile of a two-sided 95% interval (Wilson's interval).
Z95 = 1.959963984540054


def interquartile_mean(values: Any, axis: int | None = None) -> Any:
    """rliable's IQM: the 25% trimmed mean (``scipy.stats.trim_mean``) of ``values`` flattened, or along ``axis``.

    Pass the runs x tasks matrix of scores (rliable's ``aggregate_iqm``); below 4 values it is the mean.
    """
    from scipy.stats import trim_mean

    x = np.asarray(values, dtype=float)
    if x.size == 0:
        return math.nan
    out = trim_mean(x, 0.25, axis=axis)
    return float(out) if axis is None else out


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson's score interval of a success rate: covers well at small ``n``, and is never a point at 0/n or n/n."""
    if n <= 0:
        return (math.nan, math.nan)
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    lo = 0.0 if successes == 0 else max(0.0, centre - half)
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return (lo, hi)


def percentile_ci(samples: np.ndarray) -> tuple[float, float]:
    """The 95% percentile interval of bootstrap ``samples`` (non-finite ones left out; NaNs if none is left)."""
    samples = samples[np.isfinite(samples)]
    if samples.size == 0:
        return (math.nan, math.nan)
    lo, hi = np.percentile(samples, [2.5, 97.5])
    return (float(lo), float(hi))


def stratified_bootstrap(cells: Mapping[str, Mapping[str, np.ndarray]], salt: int) -> dict[str, np.ndarray]:
    """Bootstrap of each task's per-run mean scores: ``{task: (N_BOOTSTRAP, runs)}``.

    ``cells[task][run]`` are the run's episode scores on the task, in (seed, episode) order. Each
    resample draws the task's runs with replacement (rliable's stratified bootstrap: strata are
    tasks), then each drawn run's episodes with replacement; a task of one run resamples its
    episodes only. Each task has its own generator, seeded by ``salt`` and the task's name, so a
    task's resamples depend on its own episodes only (not on the other tasks of the report, nor on
    the order reports were merged in).
    """
    out = {}
    for task, runs in cells.items():
        rng = np.random.default_rng([salt, zlib.crc32(task.encode())])
        arrays = list(runs.values())
        if len(arrays) == 1:
            s = arrays[0]
            out[task] = s[rng.integers(0, s.size, size=(N_BOOTSTRAP, s.size))].mean(axis=1)[:, None]
            continue
        picks = rng.integers(0, len(arrays), size=(N_BOOTSTRAP, len(arrays)))
        boot = np.empty(picks.shape)
        for r, s in enumerate(arrays):
            chosen = picks == r
            boot[chosen] = s[rng.integers(0, s.size, size=(int(chosen.sum()), s.size))].mean(axis=1)
        out[task] = boot
    return out


def bootstrap_means(scores: Mapping[str, np.ndarray], salt: int) -> dict[str, np.ndarray]:
    """Bootstrap distribution of each task's mean score over the episodes of one run: ``N_BOOTSTRAP`` resamples."""
    return {t: cells[:, 0] for t, cells in stratified_bootstrap({t: {"": s} for t, s in scores.items()}, salt).items()}


def iqm_with_ci(scores: Mapping[str, Sequence[float]], salt: int = 5) -> dict[str, Any]:
    """rliable's IQM of the runs x tasks scores ``{task: each run's score}`` with its 95% CI (``{"iqm", "ci"}``).

    rliable's interval estimate of ``aggregate_iqm``: :func:`stratified_bootstrap` with one value
    per run, so each resample draws every task's runs with replacement (strata: tasks).
    """
    cells = {t: {str(i): np.array([float(v)]) for i, v in enumerate(vals)} for t, vals in scores.items()}
    boot = stratified_bootstrap(cells, salt=salt)
    point = interquartile_mean(np.concatenate([np.asarray(v, dtype=float) for v in scores.values()]))
    ci = percentile_ci(interquartile_mean(np.concatenate(list(boot.values()), axis=1), axis=1))
    return {"iqm": float(point), "ci": ci}


def std_over_seeds(values: Sequence[float]) -> float:
    """The spread of one number over seeds (runs): the sample standard deviation (``ddof=1``), 0 for one value.

    The one convention of every "mean +- std over seeds" the suite writes (rliable reports
    intervals; where a plain spread is printed, it is this one).
    """
    arr = np.asarray(values, dtype=float)
    return float(arr.std(ddof=1)) if arr.size > 1 else 0.0


def spread(values: Sequence[float | None]) -> dict[str, Any]:
    """Mean and :func:`std_over_seeds` of the finite ``values`` (``None`` and NaN left out), their count
    (``seeds``) and the values kept; ``mean`` and ``std`` are ``None`` when none is left."""
    arr = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if arr.size == 0:
        return {"mean": None, "std": None, "seeds": 0, "values": []}
    return {"mean": float(arr.mean()), "std": std_over_seeds(arr), "seeds": int(arr.size), "values": arr.tolist()}
