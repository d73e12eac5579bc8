"""The regressor behind the identification metrics (:mod:`compenv.eval.identification`).

Checks of the latent blocks given, standardization, the fit / held-out subsamples (disjoint, or of
disjoint groups such as episodes), cross-validation folds, and RBF kernel ridge with its ``alpha``
and ``gamma`` chosen by cross-validated ``R^2`` (:func:`select_and_fit`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from compenv._checks import int_at_least

__all__ = [
    "as_blocks",
    "check_grid",
    "check_groups",
    "fit_and_eval_indices",
    "group_folds",
    "grouped_fit_and_eval_indices",
    "r2",
    "same_leading",
    "select_and_fit",
    "standardizer",
]


def as_blocks(blocks: Mapping[str, Any], what: str, ndim: int = 2) -> dict[str, np.ndarray]:
    """``{name: float64 array}`` with ``ndim`` dims each (a missing feature axis is added), finite."""
    if not isinstance(blocks, Mapping) or not blocks:
        raise ValueError(f"{what} must be a non-empty mapping of block name to array, got {type(blocks).__name__}")
    out: dict[str, np.ndarray] = {}
    for name, value in blocks.items():
        try:
            arr = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError) as err:
            raise ValueError(f"{what} block {name!r}: not a numeric array ({err})") from None
        if arr.ndim == ndim - 1:
            arr = arr[..., None]
        if arr.ndim != ndim or arr.shape[-1] == 0:
            want = "(N, d)" if ndim == 2 else "(episodes, horizon, d)"
            raise ValueError(f"{what} block {name!r}: expected shape {want}, got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{what} block {name!r}: contains NaN or infinite values")
        out[str(name)] = arr
    return out


def same_leading(groups: Sequence[tuple[str, dict[str, np.ndarray]]], axes: int) -> tuple[int, ...]:
    shapes = {f"{what} {name!r}": arr.shape[:axes] for what, blocks in groups for name, arr in blocks.items()}
    if len(set(shapes.values())) != 1:
        listed = ", ".join(f"{k}: {v}" for k, v in shapes.items())
        raise ValueError(f"every block must hold the same samples (leading shape), got {listed}")
    return next(iter(shapes.values()))


def check_grid(alphas: Sequence[float], gamma_scales: Sequence[float], cv: int) -> tuple[tuple, tuple, int]:
    alphas, gamma_scales = tuple(float(a) for a in alphas), tuple(float(g) for g in gamma_scales)
    if not alphas or min(alphas) <= 0:
        raise ValueError(f"alphas must be a non-empty list of numbers > 0, got {alphas}")
    if not gamma_scales or min(gamma_scales) <= 0:
        raise ValueError(f"gamma_scales must be a non-empty list of numbers > 0, got {gamma_scales}")
    cv = int_at_least("cv", cv, 2)  # folds of the cross-validation
    return alphas, gamma_scales, cv


def standardizer(fit: np.ndarray, what: str, name: str, allow_constant: bool) -> tuple[np.ndarray, np.ndarray]:
    mean, std = fit.mean(axis=0), fit.std(axis=0)
    if np.any(std == 0):
        if not allow_constant:
            raise ValueError(f"{what} block {name!r} is constant on the fit set: its R^2 is undefined")
        std = np.where(std == 0, 1.0, std)  # a constant input predicts nothing; keep it finite
    return mean, std


def group_folds(groups: np.ndarray, cv: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """``cv`` folds that keep each group (e.g. episode) whole, groups dealt to folds at random."""
    unique = np.unique(groups)
    if unique.size < cv:
        raise ValueError(f"{cv}-fold CV by group needs >= {cv} groups in the fit set, got {unique.size}")
    dealt = np.random.default_rng(seed).permutation(unique).tolist()
    fold_of = dict(zip(dealt, (np.arange(unique.size) % cv).tolist(), strict=True))
    fold = np.array([fold_of[g] for g in groups.tolist()])
    return [(np.flatnonzero(fold != k), np.flatnonzero(fold == k)) for k in range(cv)]


def select_and_fit(
    x: np.ndarray,
    targets: Sequence[np.ndarray],
    alphas: tuple,
    gamma_scales: tuple,
    *,
    cv: int,
    seed: int,
    groups: np.ndarray | None = None,
) -> list[tuple[Any, dict[str, float]]]:
    """Per target, RBF kernel ridge with ``(alpha, gamma)`` chosen by ``cv``-fold cross-validated R^2.

    The same search as scikit-learn's ``GridSearchCV(KernelRidge(kernel="rbf"), {"alpha", "gamma"},
    cv=KFold(cv, shuffle=True, random_state=seed), scoring="r2")`` (same folds, same grid order,
    the first best on ties), done faster: each fold's kernel is eigendecomposed once per ``gamma``
    and serves every ``alpha`` and every target, since they share the input ``x``. The chosen
    model is then refitted on all of ``x`` with scikit-learn's ``KernelRidge``. With ``groups``,
    the folds keep each group whole instead (:func:`group_folds`).
    """
    from sklearn.kernel_ridge import KernelRidge
    from sklearn.metrics.pairwise import rbf_kernel
    from sklearn.model_selection import KFold

    gammas = [scale / x.shape[1] for scale in gamma_scales]
    if groups is None:
        folds = list(KFold(cv, shuffle=True, random_state=seed).split(x))
    else:
        folds = group_folds(groups, cv, seed)
    # scores[t][a, g]: mean over folds of the R^2 of target t for alphas[a], gammas[g]
    scores = [np.zeros((len(alphas), len(gammas))) for _ in targets]
    for g, gamma in enumerate(gammas):
        kernel = rbf_kernel(x, gamma=gamma)
        for train, test in folds:
            eigval, eigvec = np.linalg.eigh(kernel[np.ix_(train, train)])
            cross = kernel[np.ix_(test, train)] @ eigvec
            for t, y in enumerate(targets):
                projected = eigvec.T @ y[train]
                for a, alpha in enumerate(alphas):
                    pred = cross @ (projected / (eigval + alpha)[:, None])
                    scores[t][a, g] += r2(y[test], pred) / cv
    fitted = []
    for t, y in enumerate(targets):
        a, g = np.unravel_index(np.argmax(scores[t]), scores[t].shape)  # row-major: alpha outer, as GridSearchCV
        best = {"alpha": float(alphas[a]), "gamma": float(gammas[g]), "cv_r2": float(scores[t][a, g])}
        model = KernelRidge(kernel="rbf", alpha=best["alpha"], gamma=best["gamma"]).fit(x, y)
        fitted.append((model, best))
    return fitted


def r2(y: np.ndarray, pred: np.ndarray) -> float:
    """R^2 averaged over target dims (standardized targets: each dim weighs the same)."""
    from sklearn.metrics import r2_score

    return float(r2_score(y, pred, multioutput="uniform_average"))


def check_groups(groups: Any, n: int) -> np.ndarray | None:
    if groups is None:
        return None
    groups = np.asarray(groups)
    if groups.shape != (n,):
        raise ValueError(f"groups must hold one id per sample, shape ({n},), got {groups.shape}")
    return groups


def grouped_fit_and_eval_indices(
    groups: np.ndarray, fit_size: int, eval_size: int, cv: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Fit and eval indices from disjoint groups (groups dealt at random, in proportion to the sizes)."""
    unique = rng.permutation(np.unique(groups))
    if unique.size < cv + 1:
        raise ValueError(f"{unique.size} groups are too few: the fit set needs >= {cv} ({cv}-fold CV), the eval set 1")
    n_fit_groups = min(unique.size - 1, max(cv, round(unique.size * fit_size / (fit_size + eval_size))))
    in_fit = np.isin(groups, unique[:n_fit_groups])
    fit_pool, eval_pool = rng.permutation(np.flatnonzero(in_fit)), rng.permutation(np.flatnonzero(~in_fit))
    fit_idx, eval_idx = fit_pool[:fit_size], eval_pool[:eval_size]
    if fit_idx.size < 2 * cv or eval_idx.size < 2:
        raise ValueError(f"too few samples: fit {fit_idx.size} (needs >= {2 * cv}), eval {eval_idx.size} (needs >= 2)")
    return fit_idx, eval_idx


def fit_and_eval_indices(n: int, fit_size: int, eval_size: int, cv: int, rng: np.random.Generator):
    """Disjoint random fit and eval indices; with fewer than ``fit + eval`` samples, shares of ``n``."""
    if n >= fit_size + eval_size:
        n_fit, n_eval = fit_size, eval_size
    else:
        n_fit = int(n * fit_size / (fit_size + eval_size))
        n_eval = n - n_fit
    if n_fit < 2 * cv or n_eval < 2:
        raise ValueError(f"{n} samples are too few: the fit set needs >= {2 * cv} ({cv}-fold CV) and the eval set >= 2")
    order = rng.permutation(n)
    return order[:n_fit], order[n_fit : n_fit + n_eval]
