"""CompSynth: the WM3C paper's synthetic compositional process, whose true latent state is known.

The process follows the paper's equations 1-2 and the assumptions of its theorem 1 (section
"Synthetic Data", appendix "Numerical Simulation"):

- the latent ``s_t`` has 6 dimensions, three components ``c1, c2, c3`` of 2 dimensions each;
  component ``c_i`` is controlled by the language component ``l_i`` (3 values each, 27 tasks);
- transition: ``c_{i,t} ~ N(mu_i(l_i, s_{t-1}, a_{t-1}), noise_std^2 I)``, ``mu_i`` a random MLP
  of the token's embedding (its own embedding layer, of a different size per component), of
  ``s_{t-1}`` and of the one-hot action; the noise is independent across dimensions given the
  parents (assumption 4), and the density is smooth and positive everywhere (assumptions 2-3);
- emission: ``[o_t, r_t] = g(s_t) + obs_noise_std * eps_t`` with ``g`` a smooth leaky-ReLU MLP of
  well-conditioned square weights (condition number checked), invertible from ``o_t`` alone
  (assumption 1; :meth:`SynthProcess.invert_observation` inverts it);
- the token changes the conditional density enough that assumption 5 holds:
  :func:`check_assumption5` measures it on the sampled process.

All parameters come from one ``process_seed``: the 27 tasks share one world and differ only in
their tokens. :class:`CompSynthEnv` is one task as a Gymnasium environment (``info["latent"]`` is
the true ``s_t``); :func:`rollouts` generates many episodes at once, in numpy, for offline training.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from compenv._checks import int_at_least
from compenv.tasks.catalog import TaskSpec, get_family, get_task
from compenv.tasks.splits import Split, load_split

FAMILY = "synthetic"
#: Latent components, in latent order; ``c_i`` is controlled by ``LANGUAGE_COMPONENTS[i]``.
COMPONENTS = ("c1", "c2", "c3")
LANGUAGE_COMPONENTS = ("l1", "l2", "l3")
COMPONENT_DIM = 2
LATENT_DIM = COMPONENT_DIM * len(COMPONENTS)
#: Where each component lies in the latent vector ``s_t``.
COMPONENT_SLICES: Mapping[str, slice] = {
    c: slice(i * COMPONENT_DIM, (i + 1) * COMPONENT_DIM) for i, c in enumerate(COMPONENTS)
}
CONTROLLED_BY: Mapping[str, str] = dict(zip(COMPONENTS, LANGUAGE_COMPONENTS, strict=True))
N_ACTIONS = 3
N_TOKEN_VALUES = 3
OBS_DIM = LATENT_DIM
#: Observations are clipped to +-OBS_BOUND so that they lie in a finite Box (Gymnasium's checker
#: asks for one). The default process's observations stay within a few units: reaching it would
#: take a latent hundreds of standard deviations out.
OBS_BOUND = 1000.0
DEFAULT_LENGTH = 50
#: Standard normals one episode draws per time step: the transition noise, then the
#: observation-and-reward noise. A reset draws :attr:`SynthProcess.reset_draws`. See :func:`rollouts`.
DRAWS_PER_STEP = LATENT_DIM + OBS_DIM + 1
#: The noise is drawn in single precision (twice as fast to draw; its values are what they are, for
#: the env and the batch generator alike); the latents are computed in double precision.
NOISE_DTYPE = np.float32
POLICIES = ("random",)
SHIFT_MAX_CONDITION = 3.0


def latent_blocks(latents: np.ndarray) -> dict[str, np.ndarray]:
    """Split latents ``(..., 6)`` into ``{"c1": (..., 2), "c2": ..., "c3": ...}`` (views)."""
    latents = np.asarray(latents)
    if latents.shape[-1] != LATENT_DIM:
        raise ValueError(f"latents must have {LATENT_DIM} dims in the last axis, got shape {latents.shape}")
    return {c: latents[..., sl] for c, sl in COMPONENT_SLICES.items()}


# ------------------------------------------------------------------------------------ config
@dataclass(frozen=True)
class SynthConfig:
    """Shape of the process; the defaults are the suite's CompSynth (the 27 registered tasks).

    Args:
        embedding_dims: size of each language component's embedding layer (``l1, l2, l3``).
        hidden_dim: hidden units of each component's transition MLP.
        persistence: weight of ``c_{i,t-1}`` in the mean of ``c_{i,t}``, in [0, 1).
        cross_coupling: scale of the other components' ``s_{t-1}`` dims in each transition MLP's
            input (0: each component sees only its own past; the paper allows all of ``s_{t-1}``).
        action_strength: scale of the one-hot action in the transition MLPs' input.
        token_strength: scale of the token embedding in the transition MLPs' input.
        token_shift: size of the token's own shift of each component's mean (its largest
            coordinate from the three values' centre). With ``token_strength`` 0 too, tokens have
            no effect: a degenerate process that breaks assumption 5.
        noise_std: standard deviation of the transition noise, per latent dim.
        init_std: standard deviation of the latent the burn-in starts from (zero mean, every task).
        burn_in: unobserved steps (uniform random actions, the task's tokens) from that latent to
            ``s_0``, so that episodes start in the process's stationary regime: without them every
            component relaxes from the same start at once, and the time since reset, shared by all
            components, would make them look dependent.
        obs_noise_std: standard deviation of the noise added to ``[o_t, r_t]``.
        mixing_layers: hidden layers of the emission MLP ``g``.
        leaky_slope: slope of the smooth leaky ReLU of ``g`` for very negative inputs, in (0, 1).
        max_condition: largest condition number allowed for each square weight of ``g``.
    """

    embedding_dims: tuple[int, ...] = (2, 3, 4)
    hidden_dim: int = 32
    persistence: float = 0.5
    cross_coupling: float = 0.05
    action_strength: float = 0.5
    token_strength: float = 0.2
    token_shift: float = 0.5
    noise_std: float = 0.5
    init_std: float = 1.0
    burn_in: int = 10
    obs_noise_std: float = 0.01
    mixing_layers: int = 2
    leaky_slope: float = 0.2
    max_condition: float = 4.0

    def __post_init__(self) -> None:
        dims = tuple(self.embedding_dims)
        if len(dims) != len(LANGUAGE_COMPONENTS):
            raise ValueError(f"embedding_dims needs one size per language component (3), got {self.embedding_dims!r}")
        object.__setattr__(self, "embedding_dims", tuple(int_at_least("each embedding_dims entry", d, 1) for d in dims))
        object.__setattr__(self, "hidden_dim", int_at_least("hidden_dim", self.hidden_dim, 1))
        object.__setattr__(self, "mixing_layers", int_at_least("mixing_layers", self.mixing_layers, 1))
        int_at_least("burn_in", self.burn_in, 0)
        checks = {
            "persistence": (self.persistence, 0.0, 1.0, "[0, 1)"),
            "cross_coupling": (self.cross_coupling, 0.0, np.inf, ">= 0"),
            "action_strength": (self.action_strength, 0.0, np.inf, ">= 0"),
            "token_strength": (self.token_strength, 0.0, np.inf, ">= 0"),
            "token_shift": (self.token_shift, 0.0, np.inf, ">= 0"),
            "obs_noise_std": (self.obs_noise_std, 0.0, np.inf, ">= 0"),
        }
        for name, (value, low, high, allowed) in checks.items():
            if not isinstance(value, (int, float, np.number)) or isinstance(value, bool) or not low <= value < high:
                raise ValueError(f"{name} must be a number {allowed}, got {value!r}")
        for name in ("noise_std", "init_std"):
            value = getattr(self, name)
            if not isinstance(value, (int, float, np.number)) or isinstance(value, bool) or not 0 < value < np.inf:
                raise ValueError(f"{name} must be a number > 0, got {value!r}")
        if not 0 < self.leaky_slope < 1:
            raise ValueError(f"leaky_slope must be in (0, 1), got {self.leaky_slope!r}")
        if not self.max_condition > 1:
            raise ValueError(f"max_condition must be > 1, got {self.max_condition!r}")

    @classmethod
    def from_overrides(cls, overrides: Mapping[str, Any] | SynthConfig | None = None) -> SynthConfig:
        """The default config with ``overrides`` applied; an unknown key is an error."""
        if isinstance(overrides, SynthConfig):
            return overrides
        overrides = dict(overrides or {})
        allowed = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(overrides) - set(allowed))
        if unknown:
            raise ValueError(f"unknown SynthConfig keys {unknown}; allowed: {', '.join(allowed)}")
        if "embedding_dims" in overrides and not isinstance(overrides["embedding_dims"], (list, tuple)):
            raise ValueError(f"embedding_dims must be a list of 3 ints, got {overrides['embedding_dims']!r}")
        return cls(**overrides)

    def to_dict(self) -> dict[str, Any]:
        """The config as JSON-serializable values."""
        out = dataclasses.asdict(self)
        out["embedding_dims"] = list(self.embedding_dims)
        return out


# ------------------------------------------------------------------------------------ process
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
    w_action: np.ndarray  # (hidden, N_ACTIONS)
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
            self._sample_component(rng, i, cfg) for i in range(len(COMPONENTS))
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
                (c.token_bias[tasks[:, i]][:, None, :] + c.w_action.T[None, :, :] + c.bias).reshape(-1, cfg.hidden_dim)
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
    def _sample_component(rng: np.random.Generator, i: int, cfg: SynthConfig) -> _ComponentTransition:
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
        w_action = rng.normal(0.0, 1.0, (hidden, N_ACTIONS)) * cfg.action_strength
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
    def _check_batch(latents: np.ndarray, actions: np.ndarray, token_ids: np.ndarray):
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
        latents, _, token_ids = self._check_batch(latents, np.zeros(len(latents), dtype=np.int64), token_ids)
        task = self.task_index(token_ids)
        for k in range(self.config.burn_in):
            start = LATENT_DIM + k * (N_ACTIONS + LATENT_DIM)
            actions = noise[:, start : start + N_ACTIONS].argmax(axis=1)
            step_noise = noise[:, start + N_ACTIONS : start + N_ACTIONS + LATENT_DIM]
            latents = self._mean(latents, actions, task) + self.config.noise_std * step_noise
        return latents

    def transition_mean(self, latents: np.ndarray, actions: np.ndarray, token_ids: np.ndarray) -> np.ndarray:
        """Mean of ``s_t`` ``(n, 6)`` given ``s_{t-1}``, ``a_{t-1}`` and the task's token ids.

        Component ``c_i``'s mean is ``persistence * c_{i,t-1} + W_out tanh(W_s s_{t-1} + W_a a +
        W_t e_i(l_i) + b) + shift_i(l_i)``; the three MLPs run as one block-diagonal network.
        """
        latents, actions, token_ids = self._check_batch(latents, actions, token_ids)
        return self._mean(latents, actions, self.task_index(token_ids))

    def task_index(self, token_ids: np.ndarray) -> np.ndarray:
        """The index in ``0..26`` of each row of token ids ``(n, 3)`` (``l1`` the most significant)."""
        return np.asarray(token_ids) @ self._task_radix

    def _mean(self, latents: np.ndarray, actions: np.ndarray, task: np.ndarray) -> np.ndarray:
        """:meth:`transition_mean` on checked inputs, with the task index precomputed."""
        pre = latents.astype(np.float32) @ self._w_state
        pre += self._offsets[task * N_ACTIONS + actions]
        return self.config.persistence * latents + np.tanh(pre, out=pre) @ self._w_out + self._shifts[task]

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


# ------------------------------------------------------------------------------------ assumption 5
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


# ------------------------------------------------------------------------------------ environment
def _as_observation(obs: np.ndarray) -> np.ndarray:
    """The float32 observation, within the observation space's bounds."""
    return np.clip(obs, -OBS_BOUND, OBS_BOUND).astype(np.float32)


class CompSynthEnv(gym.Env):
    """One CompSynth task: the synthetic process under that task's tokens.

    Observations are ``o_t`` (6 float32); the reward is ``r_t`` (the last output of ``g``);
    actions are ``Discrete(3)`` (the paper's one-hot of dimension 3). An episode lasts ``length``
    steps and is then truncated. ``info["latent"]`` is the true ``s_t``; ``component_slices``
    says where each component lies in it.

    Args:
        task: task name from the catalog (``"synth-012"``).
        length: steps per episode.
        process_seed: the seed of every process parameter (the same for all tasks of one world).
        process_config: overrides of :class:`SynthConfig` (a JSON-serializable mapping).
        include_tokens: observe a Dict of ``observation`` and ``tokens`` (MultiDiscrete ids).
    """

    metadata: dict[str, Any] = {"render_modes": []}
    #: CompSynth tasks have no goal: the evaluation protocol scores their episodes by return.
    reports_success = False

    def __init__(
        self,
        task: str,
        length: int = DEFAULT_LENGTH,
        process_seed: int = 0,
        process_config: Mapping[str, Any] | None = None,
        include_tokens: bool = False,
        render_mode: str | None = None,
    ):
        spec = get_task(task)
        if spec.family != FAMILY:
            raise ValueError(f"task {spec.name!r} belongs to family {spec.family!r}, not to CompSynth ({FAMILY})")
        if render_mode is not None:
            raise ValueError(f"CompSynth has no rendering; render_mode must be None, got {render_mode!r}")
        self.task: TaskSpec = spec
        self.length = int_at_least("length", length, 1)
        self.process = get_process(process_seed, process_config)
        self.include_tokens = bool(include_tokens)
        self.render_mode = None
        self.action_space = spaces.Discrete(N_ACTIONS)
        observation = spaces.Box(-OBS_BOUND, OBS_BOUND, (OBS_DIM,), dtype=np.float32)
        if self.include_tokens:
            tokens = spaces.MultiDiscrete(get_family(FAMILY).nvec)
            self.observation_space: spaces.Space = spaces.Dict({"observation": observation, "tokens": tokens})
        else:
            self.observation_space = observation
        self._token_ids = np.asarray(spec.token_ids, dtype=np.int64)
        self._latent: np.ndarray | None = None
        self._obs: np.ndarray | None = None
        self._steps: int | None = None

    @property
    def component_slices(self) -> dict[str, slice]:
        """Where each component (``c1``, ``c2``, ``c3``) lies in ``info["latent"]``."""
        return dict(COMPONENT_SLICES)

    @property
    def latent(self) -> np.ndarray:
        """The current true latent ``s_t`` (also ``info["latent"]``)."""
        if self._latent is None:
            raise gym.error.ResetNeeded("call reset() first")
        return self._latent.copy()

    def _observe(self) -> Any:
        if self.include_tokens:
            return {"observation": self._obs.copy(), "tokens": self._token_ids.copy()}
        return self._obs.copy()

    def _info(self) -> dict[str, Any]:
        return {
            "latent": self._latent.copy(),
            "task": self.task.name,
            "token_ids": self._token_ids.copy(),
            "step": self._steps,
        }

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode: ``s_0`` then ``o_0``, drawn from the env's generator (see :func:`rollouts`)."""
        super().reset(seed=seed)
        draws = self.np_random.standard_normal(self.process.reset_draws, dtype=NOISE_DTYPE)[None]
        split = self.process.reset_draws - OBS_DIM - 1
        self._latent = self.process.initial_latent(draws[:, :split], self._token_ids[None])
        obs, _ = self.process.observe(self._latent, draws[:, split:])
        self._latent, self._obs = self._latent[0], _as_observation(obs[0])
        self._steps = 0
        return self._observe(), self._info()

    def step(self, action):
        """Draw ``s_t`` from the transition under this task's tokens, then ``[o_t, r_t]``."""
        if self._steps is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        if self._steps >= self.length:
            raise gym.error.ResetNeeded(f"the episode ended after {self.length} steps (truncated); call reset()")
        if not self.action_space.contains(action):
            raise ValueError(f"action must be an int in [0, {N_ACTIONS}), got {action!r}")
        draws = self.np_random.standard_normal(DRAWS_PER_STEP, dtype=NOISE_DTYPE)[None]
        latent = self.process.step_latent(
            self._latent[None], np.array([int(action)]), self._token_ids[None], draws[:, :LATENT_DIM]
        )
        obs, reward = self.process.observe(latent, draws[:, LATENT_DIM:])
        self._latent, self._obs = latent[0], _as_observation(obs[0])
        self._steps += 1
        return self._observe(), float(np.float32(reward[0])), False, self._steps >= self.length, self._info()


# ------------------------------------------------------------------------------------ batch rollouts
@dataclass(frozen=True)
class Rollouts:
    """Episodes generated by :func:`rollouts` (``E`` episodes of ``T`` steps).

    Attributes:
        observations: ``(E, T + 1, 6)`` float32, ``o_0 .. o_T``.
        actions: ``(E, T)`` int64, ``a_t`` taken after ``o_t``.
        rewards: ``(E, T)`` float32, the reward of step ``t + 1`` (``r_{t+1}``).
        latents: ``(E, T + 1, 6)`` float64, the true ``s_0 .. s_T``.
        token_ids: ``(E, 3)`` int64, the task's id per language component.
        tasks: the task name of each episode.
        episode_seeds: ``(E,)``: ``env.reset(seed=episode_seeds[e])`` replays episode ``e``.
    """

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    latents: np.ndarray
    token_ids: np.ndarray
    tasks: tuple[str, ...]
    episode_seeds: np.ndarray
    process_seed: int
    split: str
    phase: str | None

    def __len__(self) -> int:
        return len(self.tasks)

    def blocks(self) -> dict[str, np.ndarray]:
        """The true latents of every step as blocks ``{"c1": (E * (T + 1), 2), ...}`` (for ``block_r2``)."""
        return {c: b.reshape(-1, COMPONENT_DIM) for c, b in latent_blocks(self.latents).items()}

    def episode_ids(self) -> np.ndarray:
        """The episode of each row of :meth:`blocks` ``(E * (T + 1),)``: ``block_r2(..., groups=...)``."""
        return np.repeat(np.arange(len(self.tasks)), self.latents.shape[1])


def _split_tasks(split: str | Split, phase: str | None) -> tuple[Split, list[TaskSpec]]:
    sp = load_split(split)
    if sp.family != FAMILY:
        raise ValueError(f"split {sp.name!r} is of family {sp.family!r}; rollouts need a {FAMILY!r} split")
    if phase not in ("train", "test", None):
        raise ValueError(f"unknown phase {phase!r}; allowed: train, test, None (both)")
    return sp, sp.tasks(phase)


def rollouts(
    split: str | Split = "synthetic",
    phase: str | None = "train",
    episodes: int = 240,
    length: int = DEFAULT_LENGTH,
    policy: str | Callable[[np.ndarray], np.ndarray] = "random",
    seed: int = 0,
    *,
    process_seed: int = 0,
    process_config: Mapping[str, Any] | None = None,
) -> Rollouts:
    """Generate ``episodes`` episodes of ``length`` steps over the tasks of ``split``'s ``phase``.

    Episode ``e`` runs task ``tasks[e % n_tasks]`` (split order), so ``episodes = k * n_tasks``
    gives ``k`` per task. Time steps loop in Python, episodes are one numpy batch. ``policy`` is
    ``"random"`` (uniform actions) or a callable from observations ``(E, 6)`` to actions ``(E,)``.

    The same ``seed`` gives the same episodes, and each equals (up to single-precision rounding
    of the transition's hidden layer, ~1e-6) stepping
    ``CompSynthEnv(tasks[e], length, process_seed)`` by hand after ``reset(seed=episode_seeds[e])``
    with ``actions[e]``: episode ``e`` draws its noise from ``numpy.random.default_rng(episode_seeds[e])``
    in the env's order (:attr:`SynthProcess.reset_draws` standard normals at reset, then
    :data:`DRAWS_PER_STEP` per step: transition noise first, observation noise second).
    """
    sp, specs = _split_tasks(split, phase)
    episodes, length = int_at_least("episodes", episodes, 1), int_at_least("length", length, 1)
    if not (policy in POLICIES or callable(policy)):
        raise ValueError(f"unknown policy {policy!r}; allowed: {', '.join(POLICIES)} or a callable")
    process = get_process(process_seed, process_config)
    seed_seq, action_seq = np.random.SeedSequence(seed).spawn(2)
    episode_seeds = np.random.default_rng(seed_seq).integers(0, 2**31 - 1, size=episodes, dtype=np.int64)
    # every episode's own noise stream, drawn whole: identical to the env's reset-then-step draws
    reset_draws = process.reset_draws
    stream = np.empty((episodes, reset_draws + length * DRAWS_PER_STEP), dtype=NOISE_DTYPE)
    for e, episode_seed in enumerate(episode_seeds):  # one generator per episode; the draws are bulk
        np.random.default_rng(int(episode_seed)).standard_normal(out=stream[e], dtype=NOISE_DTYPE)
    reset_noise = stream[:, :reset_draws]
    # (T, E, draws), contiguous per time step
    noise = np.ascontiguousarray(stream[:, reset_draws:].reshape(episodes, length, DRAWS_PER_STEP).transpose(1, 0, 2))
    chosen = [specs[e % len(specs)] for e in range(episodes)]
    token_ids = np.array([s.token_ids for s in chosen], dtype=np.int64)
    random_actions = np.random.default_rng(action_seq).integers(N_ACTIONS, size=(episodes, length), dtype=np.int64)

    observations = np.empty((episodes, length + 1, OBS_DIM), dtype=np.float32)
    latents = np.empty((episodes, length + 1, LATENT_DIM), dtype=np.float64)
    actions = np.empty((episodes, length), dtype=np.int64)
    rewards = np.empty((episodes, length), dtype=np.float32)
    latent = process.initial_latent(reset_noise[:, : reset_draws - OBS_DIM - 1], token_ids)
    obs, _ = process.observe(latent, reset_noise[:, reset_draws - OBS_DIM - 1 :])
    latents[:, 0], observations[:, 0] = latent, _as_observation(obs)
    task = process.task_index(token_ids)
    for t in range(length):
        if policy == "random":
            act = random_actions[:, t]
        else:
            act = np.asarray(policy(observations[:, t]))
            if act.shape != (episodes,) or not np.issubdtype(act.dtype, np.integer):
                raise ValueError(f"policy must return {episodes} int actions, got shape {act.shape} dtype {act.dtype}")
        if policy != "random":
            process._check_batch(latent, act, token_ids)
        latent = process._mean(latent, act, task) + process.config.noise_std * noise[t, :, :LATENT_DIM]
        obs, reward = process.observe(latent, noise[t, :, LATENT_DIM:])
        actions[:, t], latents[:, t + 1], observations[:, t + 1], rewards[:, t] = (
            act,
            latent,
            _as_observation(obs),
            reward,
        )
    return Rollouts(
        observations=observations,
        actions=actions,
        rewards=rewards,
        latents=latents,
        token_ids=token_ids,
        tasks=tuple(s.name for s in chosen),
        episode_seeds=episode_seeds,
        process_seed=process.process_seed,
        split=sp.name,
        phase=phase,
    )


def task_name(token_values: Sequence[int]) -> str:
    """The CompSynth task of token values ``(l1, l2, l3)``, e.g. ``(0, 1, 2) -> "synth-012"``."""
    values = tuple(int(v) for v in token_values)
    if len(values) != len(LANGUAGE_COMPONENTS) or not all(0 <= v < N_TOKEN_VALUES for v in values):
        raise ValueError(f"token_values must be 3 ints in [0, {N_TOKEN_VALUES}), got {tuple(token_values)!r}")
    return "synth-" + "".join(str(v) for v in values)
