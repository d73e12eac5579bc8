"""Reference agents: uniformly random actions, and Meta-World's scripted experts.

Both follow the agent protocol of the suite: ``reset(task)`` at each episode start, then
``act(obs, info) -> action``.
"""

from __future__ import annotations

import warnings
from typing import Any

import gymnasium as gym
import numpy as np

from compenv.tasks.catalog import TaskSpec, get_task


class RandomAgent:
    """Uniformly random actions in ``[-1, 1]^4``, reproducible for a seed."""

    name = "random"

    def __init__(self, seed: int | None = None):
        self.action_space = gym.spaces.Box(-1.0, 1.0, (4,), dtype=np.float32)
        self.action_space.seed(seed)

    def reset(self, task: TaskSpec | str) -> None:
        """Nothing to do: the random agent ignores the task."""

    def act(self, obs: Any, info: dict[str, Any]) -> np.ndarray:
        return self.action_space.sample()

    def adapt(self, task: TaskSpec, env: gym.Env, steps: int) -> None:
        """Nothing to learn: the random agent stays random (a baseline for adaptation curves)."""


class ExpertAgent:
    """Meta-World's scripted policy for the task, driven by the true state in ``info["state"]``.

    It works in every observation mode, since CompMW puts the 39-float state into ``info``.
    """

    name = "expert"

    def __init__(self) -> None:
        self._policy = None
        self._task: TaskSpec | None = None

    def reset(self, task: TaskSpec | str) -> None:
        from metaworld.policies import ENV_POLICY_MAP

        self._task = get_task(task)
        if self._task.metaworld_name not in ENV_POLICY_MAP:
            raise ValueError(f"Meta-World has no scripted policy for task {self._task.name!r}")
        self._policy = ENV_POLICY_MAP[self._task.metaworld_name]()

    def act(self, obs: Any, info: dict[str, Any]) -> np.ndarray:
        if self._policy is None:
            raise RuntimeError("call reset(task) before act()")
        if "state" not in info:
            raise KeyError("the expert needs the true state in info['state'] (a CompMW environment provides it)")
        with warnings.catch_warnings():
            # the scripted policies warn whenever their P-control output leaves [-1, 1];
            # the expert clips to the action space, so the warning says nothing here
            warnings.simplefilter("ignore", UserWarning)
            action = self._policy.get_action(np.asarray(info["state"]))
        return np.clip(action, -1.0, 1.0).astype(np.float32)


def run_episode(env: gym.Env, agent: Any, seed: int | None = None) -> dict[str, Any]:
    """One episode of ``agent`` on a CompMW ``env``: success (at any step), return, length and
    the first step at which success occurred (``None`` if never)."""
    task = get_task(env.unwrapped.task.name)
    if hasattr(agent, "reset"):
        agent.reset(task)
    obs, info = env.reset(seed=seed)
    total, length, first_success = 0.0, 0, None
    done = False
    while not done:
        obs, reward, terminated, truncated, info = env.step(agent.act(obs, info))
        total += float(reward)
        length += 1
        if info["success"] and first_success is None:
            first_success = length
        done = terminated or truncated
    return {
        "task": task.name,
        "success": first_success is not None,
        "return": total,
        "length": length,
        "first_success_step": first_success,
    }
