"""The sampled process: transition (equation 1), emission ``g`` and its inverse (equation 2)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np

from compenv._checks import int_at_least
from compenv.envs.synthetic.config import (
    COMPONENT_DIM,
    COMPONENT_SLICES,
    COMPONENTS,
    LANGUAGE_COMPONENTS,
    LATENT_DIM,
    N_ACTIONS,
    N_TOKEN_VALUES,
    OBS_DIM,
    SHIFT_MAX_CONDITION,
    SynthConfig,
)


def smooth_leaky_relu(x: np.ndarray, slope: float) -> np.ndarray:
    """``slope * x + (1 - slope) * softplus(x)``: smooth, strictly increasing, slope in (slope, 1)."""
    # softplus as max(x, 0) + log1p(exp(-|x|)): stable, and several times faster than np.logaddexp
    return slope * x + (1.0 - slope) * (np.maximum(x, 0.0) + np.log1p(np.exp(-np.abs(x))))


def _smooth_leaky_relu_grad(x: np.ndarray, slope: float) -> np.ndarray:
    return slope + (1.0 - slope) / (1.0 + np.exp(-x))


def _smooth_leaky_relu_inverse(y: np.ndarray, slope: float, iterations: int = 60) -> np.ndarray:
    """Elementwise inverse of :func:`smooth_leaky_relu` by Newton's method (it is convex and increasing)."""
    # start on the branch the value lies on: ~x for large y, ~ (y - (1-slope) log 2) / slope below
    x = np.where(y > 0, y, y / slope)
    for _ in range(iterations):
        step = (smooth_leaky_relu(x, slope) - y) / _smooth_leaky_relu_grad(x, slope)
        x = x - step
        if np.max(np.abs(step), initial=0.0) < 1e-13:
            break
    return x


def _well_conditioned(rng: np.random.Generator, n: int, max_condition: float, what: str) -> np.ndarray:
    """A random ``n x n`` Gaussian matrix (variance 1/n) with condition number <= max_condition.

    Drawn by rejection from ``rng``, so the same generator state always gives the same matrix.
    """
    for _ in range(10_000):
        weight = rng.normal(0.0, 1.0 / np.sqrt(n), (n, n))
        if np.linalg.cond(weight) <= max_condition:
            return weight
    raise ValueError(f"no {n}x{n} weight for {what} with condition number <= {max_condition} in 10000 draws")


@dataclass(frozen=True)
class _ComponentTransition:
    embedding: np.ndarray  # (N_TOKEN_VALUES, embedding_dim)
    w_state: np.ndarray  # (hidden, LATENT_DIM), input scales folded in
    w_action: np.ndarray  # (N_TOKEN_VALUES, hidden, N_ACTIONS): the action weights under each token value
    w_token: np.ndarray  # (hidden, embedding_dim)
    bias: np.ndarray  # (hidden,)
    w_out: np.ndarray  # (COMPONENT_DIM, hidden)
    token_bias: np.ndarray  # (N_TOKEN_VALUES, hidden): w_token @ embedding, scaled
    token_shift: np.ndarray  # (N_TOKEN_VALUES, COMPONENT_DIM): w_shift @ embedding, scaled


class SynthProcess:
    """The sampled process: every parameter drawn from ``process_seed`` (``config`` sets the shapes).

    Arrays are batched along the first axis: ``latents (n, 6)``, ``actions (n,)`` ints in
    ``[0, 3)``, ``token_ids (n, 3)`` ints in ``[0, 3)`` (one value per language component).
    """

    def __init__(self, process_seed: int = 0, config: SynthConfig | Mapping[str, Any] | None = None):
        self.process_seed = int_at_least("process_seed", process_seed, 0)
        self.config = cfg = SynthConfig.from_overrides(config)
        rng = np.random.default_rng([self.process_seed, 0x5E7])
        self.components: tuple[_ComponentTransition, ...] = tuple(
            self._sample_component(rng, i, cfg, self.process_seed) for i in range(len(COMPONENTS))
        )
        # emission g: square smooth-leaky layers, then a square output layer for o and a bounded reward head
        self.mixing_weights = tuple(
            _well_conditioned(rng, LATENT_DIM, cfg.max_condition, f"mixing layer {k}") for k in range(cfg.mixing_layers)
        )
        self.mixing_biases = tuple(rng.normal(0.0, 0.1, LATENT_DIM) for _ in range(cfg.mixing_layers))
        self.output_weight = _well_conditioned(rng, LATENT_DIM, cfg.max_condition, "the observation layer")
        self.output_bias = rng.normal(0.0, 0.1, OBS_DIM)
        self.reward_weight = rng.normal(0.0, 1.0 / np.sqrt(LATENT_DIM), LATENT_DIM)
        self.reward_bias = float(rng.normal(0.0, 0.1))
        self._mixing_inverses = tuple(np.linalg.inv(w) for w in self.mixing_weights)
        # the three transition MLPs as one block-diagonal network (hidden units of c1, then c2, c3)
        comps = self.components
        # the hidden layer runs in single precision (half the memory traffic of the batch generator)
        self._w_state = np.ascontiguousarray(np.concatenate([c.w_state for c in comps]).T, dtype=np.float32)
        # what depends only on the tokens and the action, tabulated per (task, action)
        self._task_radix = N_TOKEN_VALUES ** np.arange(len(COMPONENTS) - 1, -1, -1)  # (l1, l2, l3) -> index
        tasks = np.array(list(np.ndindex(*(N_TOKEN_VALUES,) * len(COMPONENTS))))  # (27, 3), in index order
        self._offsets = np.concatenate(
            [
                (c.token_bias[tasks[:, i]][:, None, :] + c.w_action[tasks[:, i]].transpose(0, 2, 1) + c.bias).reshape(
                    -1, cfg.hidden_dim
                )
                for i, c in enumerate(comps)
            ],
            axis=1,
        ).astype(np.float32)  # (27 * 3 actions, 3 * hidden)
        self._shifts = np.concatenate([c.token_shift[tasks[:, i]] for i, c in enumerate(comps)], axis=1)  # (27, 6)
        self._w_out = np.zeros((len(comps) * cfg.hidden_dim, LATENT_DIM))
        for i, c in enumerate(comps):
            self._w_out[i * cfg.hidden_dim : (i + 1) * cfg.hidden_dim, COMPONENT_SLICES[COMPONENTS[i]]] = c.w_out.T
        self._w_out = self._w_out.astype(np.float32)
        self._output_inverse = np.linalg.inv(self.output_weight)

    @staticmethod
    def _sample_component(rng: np.random.Generator, i: int, cfg: SynthConfig, rng_seed: int) -> _ComponentTransition:
        emb_dim, hidden = cfg.embedding_dims[i], cfg.hidden_dim
        # the token's own shift of the mean: three affinely independent points, well spread (the
        # matrix of their differences has condition number <= SHIFT_MAX_CONDITION), so that the
        # token's effect on the density cannot vanish anywhere (assumption 5)
        for _ in range(10_000):
            embedding = rng.normal(0.0, 1.0, (N_TOKEN_VALUES, emb_dim))
            w_shift = rng.normal(0.0, 1.0 / np.sqrt(emb_dim), (COMPONENT_DIM, emb_dim))
            shift = embedding @ w_shift.T
            if np.linalg.cond(shift[1:] - shift[0]) <= SHIFT_MAX_CONDITION:
                break
        else:  # pragma: no cover - the acceptance rate is about one half
            raise ValueError(f"no well-spread token shifts for component {COMPONENTS[i]} in 10000 draws")
        # each input group gets unit-scale pre-activations before its strength is applied
        w_state = rng.normal(0.0, 1.0 / np.sqrt(COMPONENT_DIM), (hidden, LATENT_DIM))
        scale = np.full(LATENT_DIM, cfg.cross_coupling)
        scale[COMPONENT_SLICES[COMPONENTS[i]]] = 1.0
        w_state = w_state * scale
        w_action = rng.normal(0.0, 1.0, (hidden, N_ACTIONS))
        if cfg.action_binding > 0:  # a stream of its own, so that the draws above and below are unchanged
            own = np.random.default_rng([rng_seed, 0xAC7, i]).normal(0.0, 1.0, (N_TOKEN_VALUES, hidden, N_ACTIONS))
            w_action = np.sqrt(1.0 - cfg.action_binding) * w_action + np.sqrt(cfg.action_binding) * own
        else:
            w_action = np.broadcast_to(w_action, (N_TOKEN_VALUES, hidden, N_ACTIONS))
        w_action = w_action * cfg.action_strength
        w_token = rng.normal(0.0, 1.0 / np.sqrt(emb_dim), (hidden, emb_dim)) * cfg.token_strength
        bias = rng.normal(0.0, 0.5, hidden)
        w_out = rng.normal(0.0, 1.0 / np.sqrt(hidden), (COMPONENT_DIM, hidden))
        return _ComponentTransition(
            embedding=embedding,
            w_state=w_state,
            w_action=w_action,
            w_token=w_token,
            bias=bias,
            w_out=w_out,
            token_bias=embedding @ w_token.T,
            token_shift=cfg.token_shift * shift / np.abs(shift - shift.mean(0)).max(),
        )

    # ------------------------------------------------------------------ checks of the inputs
    @staticmethod
    def check_batch(latents: np.ndarray, actions: np.ndarray, token_ids: np.ndarray):
        """``(latents, actions, token_ids)`` as arrays, checked: shapes ``(n, 6)``, ``(n,)``, ``(n, 3)``, int ranges."""
        latents = np.asarray(latents, dtype=np.float64)
        actions = np.asarray(actions)
        token_ids = np.asarray(token_ids)
        if latents.ndim != 2 or latents.shape[1] != LATENT_DIM:
            raise ValueError(f"latents must have shape (n, {LATENT_DIM}), got {latents.shape}")
        n = latents.shape[0]
        if actions.shape != (n,) or not np.issubdtype(actions.dtype, np.integer):
            raise ValueError(f"actions must be {n} ints, got shape {actions.shape} dtype {actions.dtype}")
        if actions.size and (actions.min() < 0 or actions.max() >= N_ACTIONS):
            raise ValueError(f"actions must be in [0, {N_ACTIONS}), got values from {actions.min()} to {actions.max()}")
        if token_ids.shape != (n, len(LANGUAGE_COMPONENTS)) or not np.issubdtype(token_ids.dtype, np.integer):
            raise ValueError(
                f"token_ids must be ints of shape ({n}, {len(LANGUAGE_COMPONENTS)}), got {token_ids.shape}"
            )
        if token_ids.size and (token_ids.min() < 0 or token_ids.max() >= N_TOKEN_VALUES):
            raise ValueError(f"token_ids must be in [0, {N_TOKEN_VALUES}), got {token_ids.min()} to {token_ids.max()}")
        return latents, actions, token_ids

    # ------------------------------------------------------------------ transition
    @property
    def reset_draws(self) -> int:
        """Standard normals one reset draws: ``initial_latent``'s, then the observation noise (7)."""
        return LATENT_DIM + self.config.burn_in * (N_ACTIONS + LATENT_DIM) + OBS_DIM + 1

    def initial_latent(self, noise: np.ndarray, token_ids: np.ndarray) -> np.ndarray:
        """``s_0`` ``(n, 6)`` from standard normals ``noise (n, reset_draws - 7)``.

        The first 6 give the start, ``init_std`` times them; each burn-in step then takes 3 for its
        action (their argmax: uniform over the 3 actions) and 6 for its transition noise.
        """
        noise = np.asarray(noise, dtype=np.float64)
        want = self.reset_draws - OBS_DIM - 1
        if noise.ndim != 2 or noise.shape[1] != want:
            raise ValueError(f"initial_latent needs noise of shape (n, {want}), got {noise.shape}")
        latents = self.config.init_std * noise[:, :LATENT_DIM]
        latents, _, token_ids = self.check_batch(latents, np.zeros(len(latents), dtype=np.int64), token_ids)
        task = self.task_index(token_ids)
        for k in range(self.config.burn_in):
            start = LATENT_DIM + k * (N_ACTIONS + LATENT_DIM)
            actions = noise[:, start : start + N_ACTIONS].argmax(axis=1)
            step_noise = noise[:, start + N_ACTIONS : start + N_ACTIONS + LATENT_DIM]
            latents = self.step_checked(latents, actions, task, step_noise)
        return latents

    def transition_mean(self, latents: np.ndarray, actions: np.ndarray, token_ids: np.ndarray) -> np.ndarray:
        """Mean of ``s_t`` ``(n, 6)`` given ``s_{t-1}``, ``a_{t-1}`` and the task's token ids.

        Component ``c_i``'s mean is ``persistence * c_{i,t-1} + W_out tanh(W_s s_{t-1} + W_a a +
        W_t e_i(l_i) + b) + shift_i(l_i)``; the three MLPs run as one block-diagonal network.
        """
        latents, actions, token_ids = self.check_batch(latents, actions, token_ids)
        return self._mean(latents, actions, self.task_index(token_ids))

    def task_index(self, token_ids: np.ndarray) -> np.ndarray:
        """The index in ``0..26`` of each row of token ids ``(n, 3)`` (``l1`` the most significant)."""
        return np.asarray(token_ids) @ self._task_radix

    def _mean(self, latents: np.ndarray, actions: np.ndarray, task: np.ndarray) -> np.ndarray:
        """:meth:`transition_mean` on checked inputs, with the task index precomputed."""
        pre = latents.astype(np.float32) @ self._w_state
        pre += self._offsets[task * N_ACTIONS + actions]
        return self.config.persistence * latents + np.tanh(pre, out=pre) @ self._w_out + self._shifts[task]

    def step_checked(self, latents: np.ndarray, actions: np.ndarray, task: np.ndarray, noise: np.ndarray) -> np.ndarray:
        """:meth:`step_latent` on inputs already checked (:meth:`check_batch`), with the task index
        (:meth:`task_index`) precomputed: the batch generator's step, without per-step checks."""
        return self._mean(latents, actions, task) + self.config.noise_std * noise

    def step_latent(
        self, latents: np.ndarray, actions: np.ndarray, token_ids: np.ndarray, noise: np.ndarray
    ) -> np.ndarray:
        """``s_t`` from ``s_{t-1}``, ``a_{t-1}``, token ids and standard normal ``noise (n, 6)``."""
        return self.transition_mean(latents, actions, token_ids) + self.config.noise_std * np.asarray(noise)

    def log_density(
        self, next_latents: np.ndarray, latents: np.ndarray, actions: np.ndarray, token_ids: np.ndarray
    ) -> np.ndarray:
        """Per-dim ``log p(s_{j,t} | l, s_{t-1}, a_{t-1})`` ``(n, 6)``; their sum is the joint (assumption 4)."""
        z = (np.asarray(next_latents) - self.transition_mean(latents, actions, token_ids)) / self.config.noise_std
        return -0.5 * z**2 - np.log(self.config.noise_std) - 0.5 * np.log(2 * np.pi)

    def score(
        self, next_latents: np.ndarray, latents: np.ndarray, actions: np.ndarray, token_ids: np.ndarray
    ) -> np.ndarray:
        """Per-dim ``d log p(s_{j,t} | l, s_{t-1}, a_{t-1}) / d s_{j,t}`` ``(n, 6)``."""
        mean = self.transition_mean(latents, actions, token_ids)
        return -(np.asarray(next_latents) - mean) / self.config.noise_std**2

    # ------------------------------------------------------------------ emission
    def _hidden(self, latents: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
        h, pre = np.asarray(latents, dtype=np.float64), []
        for w, b in zip(self.mixing_weights, self.mixing_biases, strict=True):
            z = h @ w.T + b
            pre.append(z)
            h = smooth_leaky_relu(z, self.config.leaky_slope)
        return h, pre

    def emit(self, latents: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Noise-free ``g(s_t)``: observations ``(n, 6)`` and rewards ``(n,)`` in (-1, 1)."""
        h, _ = self._hidden(latents)
        return h @ self.output_weight.T + self.output_bias, np.tanh(h @ self.reward_weight + self.reward_bias)

    def observe(self, latents: np.ndarray, noise: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``[o_t, r_t] = g(s_t) + obs_noise_std * noise``, ``noise (n, 7)`` standard normal."""
        obs, reward = self.emit(latents)
        noise = np.asarray(noise) * self.config.obs_noise_std
        return obs + noise[:, :OBS_DIM], reward + noise[:, OBS_DIM]

    def invert_observation(self, observations: np.ndarray) -> np.ndarray:
        """The latents ``(n, 6)`` whose noise-free observation is ``observations (n, 6)``: ``g``'s inverse."""
        h = (np.asarray(observations, dtype=np.float64) - self.output_bias) @ self._output_inverse.T
        for w_inv, b in zip(reversed(self._mixing_inverses), reversed(self.mixing_biases), strict=True):
            h = (_smooth_leaky_relu_inverse(h, self.config.leaky_slope) - b) @ w_inv.T
        return h

    def observation_jacobian(self, latents: np.ndarray) -> np.ndarray:
        """``d o_t / d s_t`` ``(n, 6, 6)`` of the noise-free emission, at each latent."""
        _, pre = self._hidden(latents)
        jac = np.broadcast_to(np.eye(LATENT_DIM), (len(pre[0]), LATENT_DIM, LATENT_DIM))
        for w, z in zip(self.mixing_weights, pre, strict=True):
            jac = _smooth_leaky_relu_grad(z, self.config.leaky_slope)[:, :, None] * (w @ jac)
        return self.output_weight @ jac

    @property
    def weight_condition_numbers(self) -> tuple[float, ...]:
        """Condition number of each square weight of ``g`` (mixing layers, then the observation layer)."""
        return tuple(float(np.linalg.cond(w)) for w in (*self.mixing_weights, self.output_weight))

    def mixing_condition(self, latents: np.ndarray) -> float:
        """Largest condition number of ``d o_t / d s_t`` over ``latents``: finite means ``g`` is locally invertible.

        It is bounded by the product of :attr:`weight_condition_numbers` times
        ``(1 / leaky_slope) ** mixing_layers``.
        """
        return float(np.linalg.cond(self.observation_jacobian(latents)).max())

    def __repr__(self) -> str:
        return f"SynthProcess(process_seed={self.process_seed}, config={self.config})"


@lru_cache(maxsize=16)
def _cached_process(process_seed: int, config: SynthConfig) -> SynthProcess:
    return SynthProcess(process_seed, config)


def get_process(process_seed: int = 0, config: SynthConfig | Mapping[str, Any] | None = None) -> SynthProcess:
    """The process of ``process_seed`` (cached: every env and rollout of one seed shares one world)."""
    return _cached_process(int_at_least("process_seed", process_seed, 0), SynthConfig.from_overrides(config))
