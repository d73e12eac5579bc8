"""The suite's vector env (one sub-env per task) as a Stable-Baselines3 ``VecEnv``.

Observations become ``{"pixels": uint8 (3, H, W), "tokens": int64 (components,)}``: channel-first
pixels as SB3's CNN policies want them, and the task's token ids (the suite's ``include_tokens``
entry). Episodes end by truncation only; SB3 gets the final observation in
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


def convert_obs(obs: Any) -> dict[str, np.ndarray]:
    """A batch of suite observations (Dict with pixels (N, H, W, 3) and tokens) in SB3's layout."""
    return {
        "pixels": np.ascontiguousarray(np.moveaxis(np.asarray(obs["pixels"]), -1, -3)),
        "tokens": np.asarray(obs["tokens"], dtype=np.int64),
    }


def sb3_observation_space(space: spaces.Dict) -> spaces.Dict:
    """The SB3 observation space of a suite Dict space with ``pixels`` and ``tokens``."""
    if not isinstance(space, spaces.Dict) or "pixels" not in space.spaces or "tokens" not in space.spaces:
        raise ValueError(f"expected a Dict observation space with 'pixels' and 'tokens', got {space}")
    h, w, c = space["pixels"].shape
    return spaces.Dict({"pixels": spaces.Box(0, 255, (c, h, w), dtype=np.uint8), "tokens": space["tokens"]})


class SuiteVecEnv(VecEnv):
    """SB3 ``VecEnv`` over a Gymnasium vector env in ``SAME_STEP`` autoreset mode."""

    def __init__(self, vec: gym.vector.VectorEnv, task_names: Sequence[str]):
        if getattr(vec, "metadata", {}).get("autoreset_mode") not in (gym.vector.AutoresetMode.SAME_STEP, None):
            raise ValueError("SuiteVecEnv needs a vector env made with autoreset_mode=SAME_STEP")
        self.vec = vec
        self.task_names = tuple(task_names)
        super().__init__(vec.num_envs, sb3_observation_space(vec.single_observation_space), vec.single_action_space)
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
        return convert_obs(obs)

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
            final = info["final_obs"][i]
            infos[i]["terminal_observation"] = {
                "pixels": np.ascontiguousarray(np.moveaxis(np.asarray(final["pixels"]), -1, 0)),
                "tokens": np.asarray(final["tokens"], dtype=np.int64),
            }
            infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
            infos[i]["is_success"] = bool(self._episode_success[i])
            self.finished.append((int(i), float(self._episode_return[i]), bool(self._episode_success[i])))
            self._episode_success[i] = False
            self._episode_return[i] = 0.0
        return convert_obs(obs), np.asarray(rewards, dtype=np.float32), dones, infos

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
    tasks: Sequence[str], size: int, action_repeat: int, vectorization_mode: str = "sync"
) -> SuiteVecEnv:
    """The suite's vector env over ``tasks`` (one sub-env each, tokens included) for SB3."""
    names = [compenv.get_task(t).name for t in tasks]
    vec = compenv.make_task_vec(
        names,
        vectorization_mode,
        vector_kwargs={"autoreset_mode": gym.vector.AutoresetMode.SAME_STEP},
        include_tokens=True,
        size=size,
        action_repeat=action_repeat,
    )
    return SuiteVecEnv(vec, names)


class TokenObservation(gym.ObservationWrapper):
    """Adds the task's ``tokens`` to a pixel env (the env the adaptation protocol hands the agent)."""

    def __init__(self, env: gym.Env, token_ids: Sequence[int], nvec: Sequence[int]):
        super().__init__(env)
        space = env.observation_space
        self.token_ids = np.asarray(token_ids, dtype=np.int64)
        tokens_space = spaces.MultiDiscrete(np.asarray(nvec))
        if isinstance(space, spaces.Box):
            self.observation_space = spaces.Dict({"pixels": space, "tokens": tokens_space})
            self._pixels_only = True
        elif isinstance(space, spaces.Dict) and "pixels" in space.spaces:
            self.observation_space = spaces.Dict({"pixels": space["pixels"], "tokens": tokens_space})
            self._pixels_only = False
        else:
            raise ValueError(f"MT-SAC needs pixel observations (obs_mode 'pixels'), got the space {space}")

    def observation(self, observation: Any) -> dict[str, np.ndarray]:
        pixels = observation if self._pixels_only else observation["pixels"]
        return {"pixels": pixels, "tokens": self.token_ids.copy()}
