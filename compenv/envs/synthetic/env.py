"""One CompSynth task as a Gymnasium environment (``CompSynth/<task>-v0``)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from compenv._checks import bool_value, horizon_spec, int_at_least
from compenv.envs.synthetic.config import (
    COMPONENT_SLICES,
    DEFAULT_LENGTH,
    DRAWS_PER_STEP,
    FAMILY,
    LATENT_DIM,
    N_ACTIONS,
    NOISE_DTYPE,
    OBS_BOUND,
    OBS_DIM,
    as_observation,
)
from compenv.envs.synthetic.process import get_process
from compenv.tasks.catalog import TaskSpec, get_family, get_task


class CompSynthEnv(gym.Env):
    """One CompSynth task: the synthetic process under that task's tokens.

    Observations are ``o_t`` (6 float32); the reward is ``r_t`` (the last output of ``g``);
    actions are ``Discrete(3)`` (the paper's one-hot of dimension 3). An episode lasts ``length``
    steps and is then truncated. With ``privileged=True``, ``info["latent"]`` is the true ``s_t``;
    ``component_slices`` says where each component lies in it. ``info`` always holds the task's
    name, its token ids and the step count.

    Args:
        task: task name from the catalog (``"synth-012"``).
        length: steps per episode.
        process_seed: the seed of every process parameter (the same for all tasks of one world).
        process_config: overrides of :class:`SynthConfig` (a JSON-serializable mapping).
        include_tokens: observe a Dict of ``observation`` and ``tokens`` (MultiDiscrete ids).
        privileged: put the true latent ``s_t`` in ``info["latent"]``. Off by default, so that a
            learning agent cannot read it; the planner needs it on (``compenv.evaluate`` makes the
            envs of privileged agents with ``privileged=True``).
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
        *,
        include_tokens: bool = False,
        render_mode: str | None = None,
        privileged: bool = False,
    ):
        spec = get_task(task)
        if spec.family != FAMILY:
            raise ValueError(f"task {spec.name!r} belongs to family {spec.family!r}, not to CompSynth ({FAMILY})")
        if render_mode is not None:
            raise ValueError(f"CompSynth has no rendering; render_mode must be None, got {render_mode!r}")
        self.task: TaskSpec = spec
        self.length = int_at_least("length", length, 1)
        self.process = get_process(process_seed, process_config)
        self.include_tokens = bool_value("include_tokens", include_tokens)
        if not isinstance(privileged, (bool, np.bool_)):
            raise ValueError(f"privileged must be True or False, got {privileged!r}")
        self.privileged = bool(privileged)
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
        self._closed = False

    @property
    def max_episode_steps(self) -> int:
        """Steps of an episode (``length``); also ``env.spec.max_episode_steps``."""
        return self.length

    @property
    def spec(self) -> gym.envs.registration.EnvSpec | None:
        return getattr(self, "_spec", None)

    @spec.setter
    def spec(self, value: gym.envs.registration.EnvSpec | None) -> None:
        self._spec = horizon_spec(value, self.length)

    def close(self) -> None:
        """Mark the env closed: stepping or resetting it afterwards is an error (it holds no resources)."""
        self._closed = True

    @property
    def component_slices(self) -> dict[str, slice]:
        """Where each component (``c1``, ``c2``, ``c3``) lies in the latent (``info["latent"]`` when privileged)."""
        return dict(COMPONENT_SLICES)

    @property
    def latent(self) -> np.ndarray:
        """The current true latent ``s_t`` (also ``info["latent"]`` when ``privileged``)."""
        if self._latent is None:
            raise gym.error.ResetNeeded("call reset() first")
        return self._latent.copy()

    def _observe(self) -> Any:
        if self.include_tokens:
            return {"observation": self._obs.copy(), "tokens": self._token_ids.copy()}
        return self._obs.copy()

    def _info(self) -> dict[str, Any]:
        info = {"task": self.task.name, "token_ids": self._token_ids.copy(), "step": self._steps}
        if self.privileged:
            info["latent"] = self._latent.copy()
        return info

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode: ``s_0`` then ``o_0``, drawn from the env's generator (see :func:`rollouts`)."""
        if self._closed:
            raise gym.error.ClosedEnvironmentError(f"{self.task.env_id} was closed; make a new env to reset")
        super().reset(seed=seed)
        draws = self.np_random.standard_normal(self.process.reset_draws, dtype=NOISE_DTYPE)[None]
        split = self.process.reset_draws - OBS_DIM - 1
        self._latent = self.process.initial_latent(draws[:, :split], self._token_ids[None])
        obs, _ = self.process.observe(self._latent, draws[:, split:])
        self._latent, self._obs = self._latent[0], as_observation(obs[0])
        self._steps = 0
        return self._observe(), self._info()

    def step(self, action):
        """Draw ``s_t`` from the transition under this task's tokens, then ``[o_t, r_t]``."""
        if self._closed:
            raise gym.error.ClosedEnvironmentError(f"{self.task.env_id} was closed; make a new env to step")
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
        self._latent, self._obs = latent[0], as_observation(obs[0])
        self._steps += 1
        return self._observe(), float(np.float32(reward[0])), False, self._steps >= self.length, self._info()
