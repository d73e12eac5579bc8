"""The numerical check of assumption 5 of theorem 1 (the token changes the density enough)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from compenv._checks import int_at_least
from compenv.envs.synthetic.config import (
    COMPONENT_SLICES,
    COMPONENTS,
    LANGUAGE_COMPONENTS,
    LATENT_DIM,
    N_ACTIONS,
    N_TOKEN_VALUES,
    OBS_DIM,
)
from compenv.envs.synthetic.process import SynthProcess, get_process


@dataclass(frozen=True)
class Assumption5Check:
    """Result of :func:`check_assumption5`: per component, the smallest singular value of the matrix.

    ``min_singular_values[c]`` is the smallest over the sampled points, ``median_singular_values[c]``
    the median; the check passes when every minimum exceeds ``tolerance``.
    """

    min_singular_values: Mapping[str, float]
    median_singular_values: Mapping[str, float]
    points: int
    tolerance: float
    reference_value: int

    @property
    def min_singular_value(self) -> float:
        """The smallest singular value over every component and point."""
        return min(self.min_singular_values.values())

    @property
    def passed(self) -> bool:
        """Whether the matrix is invertible (smallest singular value > tolerance) at every point."""
        return self.min_singular_value > self.tolerance

    def __str__(self) -> str:
        rows = [
            f"{c}: min {self.min_singular_values[c]:.4g}, median {self.median_singular_values[c]:.4g}"
            for c in self.min_singular_values
        ]
        verdict = "passed" if self.passed else "FAILED"
        return (
            f"assumption 5 {verdict} (smallest singular value {self.min_singular_value:.4g} "
            f"vs tolerance {self.tolerance:g}, {self.points} points)\n  " + "\n  ".join(rows)
        )


def check_assumption5(
    process: SynthProcess | None = None, points: int = 2000, seed: int = 0, tolerance: float = 1e-3
) -> Assumption5Check:
    """Check assumption 5 of theorem 1 numerically on the sampled process.

    For each component ``c_i`` and each of ``points`` points ``(s_{t-1}, a_{t-1}, s_t)`` visited by
    random-policy episodes over all 27 tasks, build the ``2 x 2`` matrix with entries
    ``phi'_j(k, 0) = d log p(s_{j,t} | l_i = k, ...) / d s_{j,t} - (the same for l_i = 0)`` for
    ``j`` in ``c_i``'s dims and ``k = 1, 2``, and take its smallest singular value. The check
    passes when that value exceeds ``tolerance`` at every point. (Which value is the reference
    does not change invertibility: it says the three score vectors are affinely independent.)
    """
    process = process if process is not None else get_process()
    if not isinstance(process, SynthProcess):
        raise ValueError(f"process must be a SynthProcess, got {type(process).__name__}")
    points = int_at_least("points", points, 1)
    if not tolerance >= 0:
        raise ValueError(f"tolerance must be >= 0, got {tolerance!r}")
    rng = np.random.default_rng(seed)
    # visited states: random episodes with random tokens, points taken at random steps
    episodes, length = max(1, points // 10), 20
    token_ids = rng.integers(N_TOKEN_VALUES, size=(episodes, len(LANGUAGE_COMPONENTS)))
    latents = process.initial_latent(rng.standard_normal((episodes, process.reset_draws - OBS_DIM - 1)), token_ids)
    visited_s, visited_a, visited_next = [], [], []
    for _ in range(length):
        actions = rng.integers(N_ACTIONS, size=episodes)
        nxt = process.step_latent(latents, actions, token_ids, rng.standard_normal((episodes, LATENT_DIM)))
        visited_s.append(latents)
        visited_a.append(actions)
        visited_next.append(nxt)
        latents = nxt
    pick = rng.choice(episodes * length, size=points, replace=episodes * length < points)
    prev = np.concatenate(visited_s)[pick]
    acts = np.concatenate(visited_a)[pick]
    nxt = np.concatenate(visited_next)[pick]
    mins, medians = {}, {}
    for i, comp in enumerate(COMPONENTS):
        sl = COMPONENT_SLICES[comp]
        scores = []
        for value in range(N_TOKEN_VALUES):
            tok = np.full((points, len(LANGUAGE_COMPONENTS)), 0)
            tok[:, i] = value  # the density of c_i depends on l_i only: the other tokens do not matter
            scores.append(process.score(nxt, prev, acts, tok)[:, sl])
        matrix = np.stack([scores[k] - scores[0] for k in range(1, N_TOKEN_VALUES)], axis=1)  # (points, k, j)
        smallest = np.linalg.svd(matrix, compute_uv=False)[:, -1]
        mins[comp], medians[comp] = float(smallest.min()), float(np.median(smallest))
    return Assumption5Check(mins, medians, points, float(tolerance), reference_value=0)
