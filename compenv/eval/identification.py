"""Block identification metrics: how well estimated latent blocks recover the true components.

The paper (section "Synthetic Data", after von Kugelgen et al. 2021 and Liu et al. 2023) scores a
model by the coefficient of determination ``R^2`` of predicting each true component from each
estimated one with a nonlinear regressor: a block is identified (up to an invertible map) when
its own ``R^2`` is near 1, and disentangled when the others are near 0. Here the regressor is an
RBF kernel ridge regression (scikit-learn) on standardized inputs and targets, whose ``alpha``
and ``gamma`` are chosen by cross-validation on a fit set; ``R^2`` is measured on a disjoint
held-out set. Kernel ridge is cubic in the fit size, so both sets are subsamples whose sizes are
parameters, recorded in the result.

- :func:`block_r2`: the matrix of ``R^2`` of every (estimated, true) pair of blocks.
- :func:`imagination_r2`: ``R^2`` per horizon step of latents imagined without observations
  (the paper's figure 3, right), with the regressor fitted on posterior latents.

Both return a small result that prints as a table, saves to JSON and plots to PNG
(:mod:`compenv.eval.identification_results`); the regressor and the subsampling are
:mod:`compenv.eval.regression`. Nothing here knows about any agent: it takes arrays.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from compenv._checks import int_at_least
from compenv.eval.identification_results import BlockR2, ImaginationR2
from compenv.eval.regression import (
    as_blocks,
    check_grid,
    check_groups,
    fit_and_eval_indices,
    grouped_fit_and_eval_indices,
    r2,
    same_leading,
    select_and_fit,
    standardizer,
)

__all__ = ["BlockR2", "ImaginationR2", "block_r2", "imagination_r2"]

DEFAULT_FIT_SIZE = 2000
DEFAULT_EVAL_SIZE = 1000
DEFAULT_ALPHAS = (1e-3, 1e-2, 1e-1, 1.0)
#: ``gamma = scale / d`` for a ``d``-dim standardized input (its mean squared distance is ``2 d``).
DEFAULT_GAMMA_SCALES = (0.1, 0.5, 2.0)
DEFAULT_CV = 3


def block_r2(
    estimated: Mapping[str, np.ndarray],
    true: Mapping[str, np.ndarray],
    *,
    fit_size: int = DEFAULT_FIT_SIZE,
    eval_size: int = DEFAULT_EVAL_SIZE,
    alphas: Sequence[float] = DEFAULT_ALPHAS,
    gamma_scales: Sequence[float] = DEFAULT_GAMMA_SCALES,
    cv: int = DEFAULT_CV,
    seed: int = 0,
    label: str = "",
    groups: np.ndarray | Sequence[int] | None = None,
) -> BlockR2:
    """The matrix of R^2 of predicting each true block from each estimated block.

    Args:
        estimated: ``{name: (N, d_hat)}``, e.g. a model's per-component latents.
        true: ``{name: (N, d)}`` on the same ``N`` samples, e.g. ``Rollouts.blocks()``.
        fit_size: samples (drawn at random) on which each regressor is cross-validated and fitted.
        eval_size: other samples on which R^2 is measured. With fewer than ``fit_size +
            eval_size`` samples, both shrink in proportion.
        alphas: the ridge penalties tried.
        gamma_scales: the RBF widths tried, as ``gamma = scale / d_hat`` (inputs are standardized).
        cv: folds of the cross-validation choosing ``(alpha, gamma)`` by R^2.
        seed: the subsampling and fold seed (the same indices serve every pair).
        label: a name for the result (e.g. ``"train tasks"``).
        groups: ``(N,)`` ids of the samples' groups, e.g. their episode (``Rollouts.episode_ids()``).
            Given, the fit and eval sets and the CV folds keep each group whole, so that neighbouring
            steps of one episode never sit on both sides of a split (the regressor could interpolate
            between them, which inflates every R^2, the off-diagonal included). Recommended for
            time series.
    """
    est_blocks, true_blocks = as_blocks(estimated, "estimated"), as_blocks(true, "true")
    (n,) = same_leading([("estimated", est_blocks), ("true", true_blocks)], axes=1)
    fit_size, eval_size = int_at_least("fit_size", fit_size, 1), int_at_least("eval_size", eval_size, 1)
    alphas, gamma_scales, cv = check_grid(alphas, gamma_scales, cv)
    group_ids = check_groups(groups, n)
    rng = np.random.default_rng(seed)
    if group_ids is None:
        fit_idx, eval_idx = fit_and_eval_indices(n, fit_size, eval_size, cv, rng)
    else:
        fit_idx, eval_idx = grouped_fit_and_eval_indices(group_ids, fit_size, eval_size, cv, rng)
    fit_groups = None if group_ids is None else group_ids[fit_idx]

    def standardized(blocks: dict[str, np.ndarray], what: str, allow_constant: bool) -> dict[str, tuple]:
        out = {}
        for name, arr in blocks.items():
            mean, std = standardizer(arr[fit_idx], what, name, allow_constant)
            out[name] = ((arr[fit_idx] - mean) / std, (arr[eval_idx] - mean) / std)
        return out

    xs, ys = standardized(est_blocks, "estimated", True), standardized(true_blocks, "true", False)
    matrix = np.zeros((len(xs), len(ys)))
    best: dict[str, dict[str, float]] = {}
    for i, (est_name, (x_fit, x_eval)) in enumerate(xs.items()):
        targets = [y_fit for y_fit, _ in ys.values()]
        fitted = select_and_fit(x_fit, targets, alphas, gamma_scales, cv=cv, seed=seed, groups=fit_groups)
        for j, (true_name, (_, y_eval)) in enumerate(ys.items()):
            model, best[f"{est_name}->{true_name}"] = fitted[j]
            matrix[i, j] = r2(y_eval, model.predict(x_eval))
    return BlockR2(
        matrix=matrix,
        estimated=tuple(xs),
        true=tuple(ys),
        n_samples=n,
        fit_size=len(fit_idx),
        eval_size=len(eval_idx),
        cv=cv,
        alphas=alphas,
        gamma_scales=gamma_scales,
        seed=int(seed),
        best_params=best,
        label=label,
        grouped=group_ids is not None,
    )


def _pairs(estimated: Sequence[str], true: Sequence[str], pairs: Mapping[str, str] | None) -> list[tuple[str, str]]:
    if pairs is not None:
        out = []
        for est, tru in pairs.items():
            if est not in estimated:
                raise ValueError(f"pairs: unknown estimated block {est!r}; known: {', '.join(estimated)}")
            if tru not in true:
                raise ValueError(f"pairs: unknown true block {tru!r}; known: {', '.join(true)}")
            out.append((est, tru))
        return out
    if set(estimated) == set(true):
        return [(name, name) for name in true]
    if len(estimated) == len(true):
        return list(zip(estimated, true, strict=True))
    raise ValueError(
        f"cannot pair estimated blocks {list(estimated)} with true blocks {list(true)}: "
        "give pairs={estimated_name: true_name, ...}"
    )


def imagination_r2(
    fit_estimated: Mapping[str, np.ndarray],
    fit_true: Mapping[str, np.ndarray],
    imagined: Mapping[str, np.ndarray],
    imagined_true: Mapping[str, np.ndarray],
    *,
    pairs: Mapping[str, str] | None = None,
    fit_size: int = DEFAULT_FIT_SIZE,
    alphas: Sequence[float] = DEFAULT_ALPHAS,
    gamma_scales: Sequence[float] = DEFAULT_GAMMA_SCALES,
    cv: int = DEFAULT_CV,
    seed: int = 0,
    label: str = "",
    fit_groups: np.ndarray | Sequence[int] | None = None,
) -> ImaginationR2:
    """R^2 per horizon step of imagined latents against the true latents (the paper's figure 3, right).

    For each pair (estimated block -> true block) a regressor is fitted, as in :func:`block_r2`, on
    ``fit_estimated`` / ``fit_true`` (``{name: (N, d)}``: posterior latents on the training tasks
    with their true latents); it then maps ``imagined`` (``{name: (episodes, horizon, d_hat)}``:
    latents the model rolled out without observations, e.g. on unseen tasks) to predictions
    scored against ``imagined_true`` (``{name: (episodes, horizon, d)}``) at each step, across
    episodes.

    ``pairs`` maps estimated to true block names; by default blocks of the same name are paired,
    or else blocks at the same position. ``fit_groups`` (``(N,)`` episode ids of the fit samples)
    makes the cross-validation folds keep episodes whole, as in :func:`block_r2`.
    """
    fit_est, fit_tru = as_blocks(fit_estimated, "fit_estimated"), as_blocks(fit_true, "fit_true")
    ima_est, ima_tru = as_blocks(imagined, "imagined", ndim=3), as_blocks(imagined_true, "imagined_true", ndim=3)
    (n,) = same_leading([("fit_estimated", fit_est), ("fit_true", fit_tru)], axes=1)
    episodes, horizon = same_leading([("imagined", ima_est), ("imagined_true", ima_tru)], axes=2)
    if episodes < 2:
        raise ValueError(f"R^2 per step needs >= 2 imagined episodes, got {episodes}")
    if set(fit_est) != set(ima_est) or set(fit_tru) != set(ima_tru):
        raise ValueError(
            f"the fit and imagined blocks must have the same names: estimated {sorted(fit_est)} vs "
            f"{sorted(ima_est)}, true {sorted(fit_tru)} vs {sorted(ima_tru)}"
        )
    for group, fit_blocks, ima_blocks in (("estimated", fit_est, ima_est), ("true", fit_tru, ima_tru)):
        for name in fit_blocks:
            if fit_blocks[name].shape[-1] != ima_blocks[name].shape[-1]:
                raise ValueError(
                    f"{group} block {name!r} has {fit_blocks[name].shape[-1]} dims in the fit set and "
                    f"{ima_blocks[name].shape[-1]} imagined"
                )
    matched = _pairs(list(fit_est), list(fit_tru), pairs)
    fit_size = int_at_least("fit_size", fit_size, 1)
    alphas, gamma_scales, cv = check_grid(alphas, gamma_scales, cv)
    if n < 2 * cv:
        raise ValueError(f"{n} fit samples are too few for {cv}-fold CV (need >= {2 * cv})")
    fit_group_ids = check_groups(fit_groups, n)
    rng = np.random.default_rng(seed)
    fit_idx = rng.permutation(n)[: min(n, fit_size)]
    cv_groups = None if fit_group_ids is None else fit_group_ids[fit_idx]
    matrix = np.zeros((len(matched), horizon))
    best: dict[str, dict[str, float]] = {}
    for i, (est_name, true_name) in enumerate(matched):
        x, y = fit_est[est_name][fit_idx], fit_tru[true_name][fit_idx]
        x_mean, x_std = standardizer(x, "fit_estimated", est_name, allow_constant=True)
        y_mean, y_std = standardizer(y, "fit_true", true_name, allow_constant=False)
        [(model, best[f"{est_name}->{true_name}"])] = select_and_fit(
            (x - x_mean) / x_std, [(y - y_mean) / y_std], alphas, gamma_scales, cv=cv, seed=seed, groups=cv_groups
        )
        x_ima = (ima_est[est_name] - x_mean) / x_std
        y_ima = (ima_tru[true_name] - y_mean) / y_std
        pred = model.predict(x_ima.reshape(episodes * horizon, -1)).reshape(episodes, horizon, -1)
        for h in range(horizon):
            matrix[i, h] = r2(y_ima[:, h], pred[:, h])
    return ImaginationR2(
        matrix=matrix,
        estimated=tuple(e for e, _ in matched),
        true=tuple(t for _, t in matched),
        horizon=int(horizon),
        episodes=int(episodes),
        n_fit_samples=int(n),
        fit_size=len(fit_idx),
        cv=cv,
        alphas=alphas,
        gamma_scales=gamma_scales,
        seed=int(seed),
        best_params=best,
        label=label,
    )
