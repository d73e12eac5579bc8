"""Registration of every catalog task with Gymnasium, and ``make`` by task name.

``import compenv`` calls :func:`register_envs`; the other modules of the suite import ``make``
and ``ENTRY_POINTS`` from here, never from the package's ``__init__``.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from compenv.tasks.catalog import TaskSpec, get_family, get_task

#: The environment class of each family, as a Gymnasium string entry point.
ENTRY_POINTS = {
    "metaworld": "compenv.envs.metaworld_env:CompMWEnv",
    "synthetic": "compenv.synthetic:CompSynthEnv",
}


def register_envs() -> None:
    """Register every catalog task with Gymnasium (string entry points, JSON-serializable kwargs)."""
    for family_name, entry_point in ENTRY_POINTS.items():
        for spec in get_family(family_name).tasks.values():
            if spec.env_id not in gym.registry:
                gym.register(id=spec.env_id, entry_point=entry_point, kwargs={"task": spec.name})


def make(task: str | TaskSpec, **kwargs: Any) -> gym.Env:
    """``gymnasium.make`` of a task by its name (``compenv.make("door-open", obs_mode="state")``).

    ``max_episode_steps=N`` (Gymnasium's time limit) may shorten an episode; one longer than the
    env's horizon (``env.spec.max_episode_steps``: Meta-World's 500-step episode over
    ``action_repeat``, CompSynth's ``length``) is refused, since the episode cannot run past it.
    """
    env = gym.make(get_task(task).env_id, **kwargs)
    limit, horizon = kwargs.get("max_episode_steps"), env.unwrapped.max_episode_steps
    if limit is not None and limit != -1 and (isinstance(limit, bool) or not isinstance(limit, int) or limit > horizon):
        env.close()
        raise ValueError(
            f"max_episode_steps must be an int of at most {horizon} (the horizon of {get_task(task).name} with "
            f"these settings: {_horizon_reason(env.unwrapped)}), or -1 for no time limit; got {limit!r}"
        )
    return env


def _horizon_reason(env: Any) -> str:
    if hasattr(env, "action_repeat"):
        steps = int(env._raw.max_path_length)  # Meta-World's own episode length, in its steps
        return f"Meta-World's {steps}-step episode / action_repeat {env.action_repeat}"
    return f"length {env.max_episode_steps}"
