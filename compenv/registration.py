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
    """``gymnasium.make`` of a task by its name (``compenv.make("door-open", obs_mode="state")``)."""
    return gym.make(get_task(task).env_id, **kwargs)
