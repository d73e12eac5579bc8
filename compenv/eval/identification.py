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

Both return a small result that prints as a table, saves to JSON and plots to PNG. Nothing here
knows about any agent: it takes arrays.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from compenv._checks import int_at_least
from compenv.eval.tables import markdown_table
from compenv.io import atomic_write_text, pyplot, write_png

DEFAULT_FIT_SIZE = 2000
DEFAULT_EVAL_SIZE = 1000
DEFAULT_ALPHAS = (1e-3, 1e-2, 1e-1, 1.0)
#: ``gamma = scale / d`` for a ``d``-dim standardized input (its mean squared distance is ``2 d``).
DEFAULT_GAMMA_SCALES = (0.1, 0.5, 2.0)
DEFAULT_CV = 3


# ------------------------------------------------------------------------------------ inputs
def _as_blocks(blocks: Mapping[str, Any], what: str, ndim: int = 2) -> dict[str, np.ndarray]:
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


def _same_leading(groups: Sequence[tuple[str, dict[str, np.ndarray]]], axes: int) -> tuple[int, ...]:
    shapes = {f"{what} {name!r}": arr.shape[:axes] for what, blocks in groups for name, arr in blocks.items()}
    if len(set(shapes.values())) != 1:
        listed = ", ".join(f"{k}: {v}" for k, v in shapes.items())
        raise ValueError(f"every block must hold the same samples (leading shape), got {listed}")
    return next(iter(shapes.values()))


def _check_grid(alphas: Sequence[float], gamma_scales: Sequence[float], cv: int) -> tuple[tuple, tuple, int]:
    alphas, gamma_scales = tuple(float(a) for a in alphas), tuple(float(g) for g in gamma_scales)
    if not alphas or min(alphas) <= 0:
        raise ValueError(f"alphas must be a non-empty list of numbers > 0, got {alphas}")
    if not gamma_scales or min(gamma_scales) <= 0:
        raise ValueError(f"gamma_scales must be a non-empty list of numbers > 0, got {gamma_scales}")
    cv = int_at_least("cv", cv, 2)  # folds of the cross-validation
    return alphas, gamma_scales, cv


def _standardizer(fit: np.ndarray, what: str, name: str, allow_constant: bool) -> tuple[np.ndarray, np.ndarray]:
    mean, std = fit.mean(axis=0), fit.std(axis=0)
    if np.any(std == 0):
        if not allow_constant:
            raise ValueError(f"{what} block {name!r} is constant on the fit set: its R^2 is undefined")
        std = np.where(std == 0, 1.0, std)  # a constant input predicts nothing; keep it finite
    return mean, std


def _group_folds(groups: np.ndarray, cv: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """``cv`` folds that keep each group (e.g. episode) whole, groups dealt to folds at random."""
    unique = np.unique(groups)
    if unique.size < cv:
        raise ValueError(f"{cv}-fold CV by group needs >= {cv} groups in the fit set, got {unique.size}")
    dealt = np.random.default_rng(seed).permutation(unique).tolist()
    fold_of = dict(zip(dealt, (np.arange(unique.size) % cv).tolist(), strict=True))
    fold = np.array([fold_of[g] for g in groups.tolist()])
    return [(np.flatnonzero(fold != k), np.flatnonzero(fold == k)) for k in range(cv)]


def _select_and_fit(
    x: np.ndarray,
    targets: Sequence[np.ndarray],
    alphas: tuple,
    gamma_scales: tuple,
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
    the folds keep each group whole instead (:func:`_group_folds`).
    """
    from sklearn.kernel_ridge import KernelRidge
    from sklearn.metrics.pairwise import rbf_kernel
    from sklearn.model_selection import KFold

    gammas = [scale / x.shape[1] for scale in gamma_scales]
    if groups is None:
        folds = list(KFold(cv, shuffle=True, random_state=seed).split(x))
    else:
        folds = _group_folds(groups, cv, seed)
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
                    scores[t][a, g] += _r2(y[test], pred) / cv
    fitted = []
    for t, y in enumerate(targets):
        a, g = np.unravel_index(np.argmax(scores[t]), scores[t].shape)  # row-major: alpha outer, as GridSearchCV
        best = {"alpha": float(alphas[a]), "gamma": float(gammas[g]), "cv_r2": float(scores[t][a, g])}
        model = KernelRidge(kernel="rbf", alpha=best["alpha"], gamma=best["gamma"]).fit(x, y)
        fitted.append((model, best))
    return fitted


def _r2(y: np.ndarray, pred: np.ndarray) -> float:
    """R^2 averaged over target dims (standardized targets: each dim weighs the same)."""
    from sklearn.metrics import r2_score

    return float(r2_score(y, pred, multioutput="uniform_average"))


# ------------------------------------------------------------------------------------ results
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


# ------------------------------------------------------------------------------------ metrics
def _check_groups(groups: Any, n: int) -> np.ndarray | None:
    if groups is None:
        return None
    groups = np.asarray(groups)
    if groups.shape != (n,):
        raise ValueError(f"groups must hold one id per sample, shape ({n},), got {groups.shape}")
    return groups


def _grouped_fit_and_eval_indices(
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


def _fit_and_eval_indices(n: int, fit_size: int, eval_size: int, cv: int, rng: np.random.Generator):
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
    est_blocks, true_blocks = _as_blocks(estimated, "estimated"), _as_blocks(true, "true")
    (n,) = _same_leading([("estimated", est_blocks), ("true", true_blocks)], axes=1)
    fit_size, eval_size = int_at_least("fit_size", fit_size, 1), int_at_least("eval_size", eval_size, 1)
    alphas, gamma_scales, cv = _check_grid(alphas, gamma_scales, cv)
    group_ids = _check_groups(groups, n)
    rng = np.random.default_rng(seed)
    if group_ids is None:
        fit_idx, eval_idx = _fit_and_eval_indices(n, fit_size, eval_size, cv, rng)
    else:
        fit_idx, eval_idx = _grouped_fit_and_eval_indices(group_ids, fit_size, eval_size, cv, rng)
    fit_groups = None if group_ids is None else group_ids[fit_idx]

    def standardized(blocks: dict[str, np.ndarray], what: str, allow_constant: bool) -> dict[str, tuple]:
        out = {}
        for name, arr in blocks.items():
            mean, std = _standardizer(arr[fit_idx], what, name, allow_constant)
            out[name] = ((arr[fit_idx] - mean) / std, (arr[eval_idx] - mean) / std)
        return out

    xs, ys = standardized(est_blocks, "estimated", True), standardized(true_blocks, "true", False)
    matrix = np.zeros((len(xs), len(ys)))
    best: dict[str, dict[str, float]] = {}
    for i, (est_name, (x_fit, x_eval)) in enumerate(xs.items()):
        targets = [y_fit for y_fit, _ in ys.values()]
        fitted = _select_and_fit(x_fit, targets, alphas, gamma_scales, cv, seed, groups=fit_groups)
        for j, (true_name, (_, y_eval)) in enumerate(ys.items()):
            model, best[f"{est_name}->{true_name}"] = fitted[j]
            matrix[i, j] = _r2(y_eval, model.predict(x_eval))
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
    fit_est, fit_tru = _as_blocks(fit_estimated, "fit_estimated"), _as_blocks(fit_true, "fit_true")
    ima_est, ima_tru = _as_blocks(imagined, "imagined", ndim=3), _as_blocks(imagined_true, "imagined_true", ndim=3)
    (n,) = _same_leading([("fit_estimated", fit_est), ("fit_true", fit_tru)], axes=1)
    episodes, horizon = _same_leading([("imagined", ima_est), ("imagined_true", ima_tru)], axes=2)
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
    alphas, gamma_scales, cv = _check_grid(alphas, gamma_scales, cv)
    if n < 2 * cv:
        raise ValueError(f"{n} fit samples are too few for {cv}-fold CV (need >= {2 * cv})")
    fit_group_ids = _check_groups(fit_groups, n)
    rng = np.random.default_rng(seed)
    fit_idx = rng.permutation(n)[: min(n, fit_size)]
    cv_groups = None if fit_group_ids is None else fit_group_ids[fit_idx]
    matrix = np.zeros((len(matched), horizon))
    best: dict[str, dict[str, float]] = {}
    for i, (est_name, true_name) in enumerate(matched):
        x, y = fit_est[est_name][fit_idx], fit_tru[true_name][fit_idx]
        x_mean, x_std = _standardizer(x, "fit_estimated", est_name, allow_constant=True)
        y_mean, y_std = _standardizer(y, "fit_true", true_name, allow_constant=False)
        [(model, best[f"{est_name}->{true_name}"])] = _select_and_fit(
            (x - x_mean) / x_std, [(y - y_mean) / y_std], alphas, gamma_scales, cv, seed, groups=cv_groups
        )
        x_ima = (ima_est[est_name] - x_mean) / x_std
        y_ima = (ima_tru[true_name] - y_mean) / y_std
        pred = model.predict(x_ima.reshape(episodes * horizon, -1)).reshape(episodes, horizon, -1)
        for h in range(horizon):
            matrix[i, h] = _r2(y_ima[:, h], pred[:, h])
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
