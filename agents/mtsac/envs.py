"""The suite's vector env (one sub-env per task) as a Stable-Baselines3 ``VecEnv``.

Observations become ``{"pixels": uint8 (3, H, W), "tokens": int64 (components,)}`` (channel-first
pixels as SB3's CNN policies want them) or, from Meta-World's state vector (``obs_mode="state"``),
``{"state": float32 (39,), "tokens": ...}``; ``tokens`` are the task's token ids (the suite's
``include_tokens`` entry). Episodes end by truncation only; SB3 gets the final observation in
``info["terminal_observation"]``, ``TimeLimit.truncated`` and, at each episode's end, ``is_success``
(success at any step of the episode, the suite's definition).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv

import compenv

#: the observation entry each MT-SAC observation mode reads beside the tokens
OBS_KEYS = {"pixels": "pixels", "state": "state"}


def space_obs_mode(space: spaces.Space) -> str:
    """The suite observation mode of an env's observation space (``"pixels"``, ``"state"`` or
    ``"pixels+state"``), or a description of the space when it is none of them."""
    if isinstance(space, spaces.Dict):
        keys = [k for k in ("pixels", "state") if k in space.spaces]
        return "+".join(keys) if keys else f"a Dict space with {sorted(space.spaces)}"
    if isinstance(space, spaces.Box) and len(space.shape) == 3:
        return "pixels"
    if isinstance(space, spaces.Box) and len(space.shape) == 1:
        return "state"
    return f"the space {space}"


def convert_obs(obs: Any, key: str | None = None) -> dict[str, np.ndarray]:
    """A batch of suite observations (Dict with pixels (N, H, W, 3) or state (N, 39), and tokens) in
    SB3's layout; ``key`` picks the entry (default: ``pixels`` if present, else ``state``)."""
    key = key or ("pixels" if "pixels" in obs else "state")
    if key == "pixels":
        value = np.ascontiguousarray(np.moveaxis(np.asarray(obs["pixels"]), -1, -3))
    else:
        value = np.asarray(obs["state"], dtype=np.float32)
    return {key: value, "tokens": np.asarray(obs["tokens"], dtype=np.int64)}


def sb3_observation_space(space: spaces.Dict, key: str | None = None) -> spaces.Dict:
    """The SB3 observation space of a suite Dict space with ``pixels`` or ``state``, and ``tokens``."""
    if key is None and isinstance(space, spaces.Dict):
        key = "pixels" if "pixels" in space.spaces else "state"
    if not isinstance(space, spaces.Dict) or key not in space.spaces or "tokens" not in space.spaces:
        raise ValueError(f"expected a Dict observation space with {key or 'pixels'!r} and 'tokens', got {space}")
    if key == "pixels":
        h, w, c = space["pixels"].shape
        obs_space = spaces.Box(0, 255, (c, h, w), dtype=np.uint8)
    else:
        box = space["state"]
        obs_space = spaces.Box(box.low.astype(np.float32), box.high.astype(np.float32), dtype=np.float32)
    return spaces.Dict({key: obs_space, "tokens": space["tokens"]})


class SuiteVecEnv(VecEnv):
    """SB3 ``VecEnv`` over a Gymnasium vector env in ``SAME_STEP`` autoreset mode.

    ``obs_mode`` (``"pixels"`` or ``"state"``) is the entry handed to SB3 beside the tokens; by
    default ``pixels`` when the env has them, else ``state``.
    """

    def __init__(self, vec: gym.vector.VectorEnv, task_names: Sequence[str], obs_mode: str | None = None):
        if getattr(vec, "metadata", {}).get("autoreset_mode") not in (gym.vector.AutoresetMode.SAME_STEP, None):
            raise ValueError("SuiteVecEnv needs a vector env made with autoreset_mode=SAME_STEP")
        self.vec = vec
        self.task_names = tuple(task_names)
        space = vec.single_observation_space
        if obs_mode is None:
            obs_mode = "pixels" if isinstance(space, spaces.Dict) and "pixels" in space.spaces else "state"
        if obs_mode not in OBS_KEYS:
            raise ValueError(f"unknown obs_mode {obs_mode!r}; allowed: {', '.join(OBS_KEYS)}")
        self.obs_key = OBS_KEYS[obs_mode]
        super().__init__(vec.num_envs, sb3_observation_space(space, self.obs_key), vec.single_action_space)
        self._actions: np.ndarray | None = None
        self._episode_success = np.zeros(self.num_envs, dtype=bool)
        self._episode_return = np.zeros(self.num_envs)
        #: finished episodes: (task index, return, success)
        self.finished: list[tuple[int, float, bool]] = []

    def reset(self) -> dict[str, np.ndarray]:
        seeds = None if all(s is None for s in self._seeds) else [s for s in self._seeds]
        obs, _ = self.vec.reset(seed=seeds)
        self._reset_seeds()
        self._reset_options()
        self._episode_success[:] = False
        self._episode_return[:] = 0.0
        return convert_obs(obs, self.obs_key)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, dtype=np.float32)

    def step_wait(self):
        obs, rewards, terminated, truncated, info = self.vec.step(self._actions)
        dones = np.logical_or(terminated, truncated)
        success = np.array(info.get("success", np.zeros(self.num_envs)), dtype=bool)
        # SAME_STEP autoreset: a finished env's info is its reset's; its last step's is in final_info
        final_info = info.get("final_info", {})
        if dones.any() and "success" in final_info:
            last = np.asarray(final_info["success"], dtype=bool) & dones
            success |= last & np.asarray(final_info.get("_success", dones), dtype=bool)
        self._episode_success |= success
        self._episode_return += rewards
        infos: list[dict[str, Any]] = [{"success": bool(s)} for s in success]
        for i in np.flatnonzero(dones):
            infos[i]["terminal_observation"] = convert_obs(info["final_obs"][i], self.obs_key)
            infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
            infos[i]["is_success"] = bool(self._episode_success[i])
            self.finished.append((int(i), float(self._episode_return[i]), bool(self._episode_success[i])))
            self._episode_success[i] = False
            self._episode_return[i] = 0.0
        return convert_obs(obs, self.obs_key), np.asarray(rewards, dtype=np.float32), dones, infos

    def close(self) -> None:
        self.vec.close()

    # SB3's VecEnv interface for attribute access; sub-envs are the suite's, reached by index
    def _indices(self, indices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        return [indices] if isinstance(indices, int) else list(indices)

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        values = self.vec.get_attr(attr_name)
        return [values[i] for i in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        raise NotImplementedError("SuiteVecEnv does not set sub-env attributes")

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        raise NotImplementedError("SuiteVecEnv does not call sub-env methods")

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices=None) -> list[bool]:
        return [False for _ in self._indices(indices)]


def make_train_env(
    tasks: Sequence[str], size: int, action_repeat: int, vectorization_mode: str = "sync", obs_mode: str = "pixels"
) -> SuiteVecEnv:
    """The suite's vector env over ``tasks`` (one sub-env each, tokens included) for SB3, on
    ``obs_mode`` ``"pixels"`` (``size`` x ``size``) or ``"state"`` (nothing rendered)."""
    if obs_mode not in OBS_KEYS:
        raise ValueError(f"unknown obs_mode {obs_mode!r}; MT-SAC allows: {', '.join(OBS_KEYS)}")
    names = [compenv.get_task(t).name for t in tasks]
    env_kwargs: dict[str, Any] = {"obs_mode": obs_mode, "action_repeat": action_repeat}
    if obs_mode == "pixels":
        env_kwargs["size"] = size
    vec = compenv.make_task_vec(
        names,
        vectorization_mode,
        vector_kwargs={"autoreset_mode": gym.vector.AutoresetMode.SAME_STEP},
        include_tokens=True,
        **env_kwargs,
    )
    return SuiteVecEnv(vec, names, obs_mode)


class TokenObservation(gym.ObservationWrapper):
    """Adds the task's ``tokens`` to a pixel or state env (the env the adaptation protocol hands the
    agent), keeping the entry of ``obs_mode``; an env of another mode is an error naming both."""

    def __init__(self, env: gym.Env, token_ids: Sequence[int], nvec: Sequence[int], obs_mode: str = "pixels"):
        super().__init__(env)
        space = env.observation_space
        self.token_ids = np.asarray(token_ids, dtype=np.int64)
        self.key = OBS_KEYS[obs_mode]
        tokens_space = spaces.MultiDiscrete(np.asarray(nvec))
        env_mode = space_obs_mode(space)
        if isinstance(space, spaces.Box) and env_mode == obs_mode:
            self.observation_space = spaces.Dict({self.key: space, "tokens": tokens_space})
            self._bare = True
        elif isinstance(space, spaces.Dict) and self.key in space.spaces:
            self.observation_space = spaces.Dict({self.key: space[self.key], "tokens": tokens_space})
            self._bare = False
        else:
            raise ValueError(
                f"this MT-SAC checkpoint acts on obs_mode {obs_mode!r}, the env gives obs_mode {env_mode!r}; "
                f"make the env with obs_mode={obs_mode!r}"
            )

    def observation(self, observation: Any) -> dict[str, np.ndarray]:
        value = observation if self._bare else observation[self.key]
        return {self.key: value, "tokens": self.token_ids.copy()}
