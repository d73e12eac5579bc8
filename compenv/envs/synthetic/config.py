"""CompSynth's constants (latent components, sizes, bounds, noise layout) and the process's config."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from compenv._checks import int_at_least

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


def as_observation(obs: np.ndarray) -> np.ndarray:
    """The float32 observation, within the observation space's bounds."""
    return np.clip(obs, -OBS_BOUND, OBS_BOUND).astype(np.float32)


def task_name(token_values: Sequence[int]) -> str:
    """The CompSynth task of token values ``(l1, l2, l3)``, e.g. ``(0, 1, 2) -> "synth-012"``."""
    values = tuple(int(v) for v in token_values)
    if len(values) != len(LANGUAGE_COMPONENTS) or not all(0 <= v < N_TOKEN_VALUES for v in values):
        raise ValueError(f"token_values must be 3 ints in [0, {N_TOKEN_VALUES}), got {tuple(token_values)!r}")
    return "synth-" + "".join(str(v) for v in values)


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
        action_binding: how much of each component's action weights belongs to its token value, in
            [0, 1]: the weights are ``action_strength * (sqrt(1 - b) * shared + sqrt(b) * own[v])``,
            ``shared`` one draw per component and ``own[v]`` one per token value ``v``. At 0 (the
            default) an action moves a component the same way in every task, and one constant
            action can be good everywhere; at 1 what an action does depends on the task's tokens,
            so the best policy does too, and an unseen recombination needs each component's own
            action effect composed. The ``own`` draws come from a stream of their own: at 0 the
            process is exactly the one without this setting.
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
    action_binding: float = 0.0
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
            "action_binding": (self.action_binding, 0.0, np.nextafter(1.0, np.inf), "in [0, 1]"),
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
        if overrides is not None and not isinstance(overrides, Mapping):
            raise ValueError(
                f"process_config must be a mapping of SynthConfig keys to values (e.g. {{action_strength: 2.0}}), "
                f"got {overrides!r}"
            )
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
