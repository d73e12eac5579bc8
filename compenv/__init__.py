"""compenv: Meta-World's manipulation tasks as a benchmark of compositional generalization.

``import compenv`` registers ``CompMW/<task>-v0`` for every Meta-World v3 task and
``CompSynth/<task>-v0`` for the 27 tasks of the paper's synthetic process. Nothing heavy is
imported here: Meta-World and MuJoCo load when the first environment is made, scikit-learn when
an identification metric is first asked for.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from compenv._io import atomic_path, atomic_write_bytes, atomic_write_text
from compenv.catalog import TaskSpec, UnknownTaskError, get_family, get_task, tasks
from compenv.evaluation import evaluate, evaluate_adaptation
from compenv.report import AdaptationReport, Report
from compenv.splits import Split, SplitError, available_splits, leave_combinations_out, load_split
from compenv.vector import make_split_vec, make_task_vec

__version__ = "0.1.0"

__all__ = [
    "AdaptationReport",
    "Report",
    "evaluate",
    "evaluate_adaptation",
    "ExpertAgent",
    "RandomAgent",
    "Split",
    "SplitError",
    "TaskSpec",
    "UnknownTaskError",
    "atomic_path",
    "atomic_write_bytes",
    "atomic_write_text",
    "available_splits",
    "block_r2",
    "get_family",
    "get_task",
    "identification",
    "imagination_r2",
    "leave_combinations_out",
    "load_split",
    "make",
    "make_split_vec",
    "make_task_vec",
    "register_envs",
    "synthetic",
    "tasks",
]


#: The environment class of each family, as a Gymnasium string entry point.
ENTRY_POINTS = {
    "metaworld": "compenv.metaworld_env:CompMWEnv",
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


def __getattr__(name: str) -> Any:
    # the reference agents import Meta-World's scripted policies: load them only when asked for
    if name in ("ExpertAgent", "RandomAgent"):
        from compenv import reference

        return getattr(reference, name)
    # CompSynth and its identification metrics (scikit-learn): loaded when first used
    if name in ("synthetic", "identification"):
        import importlib

        return importlib.import_module(f"compenv.{name}")
    if name in ("block_r2", "imagination_r2"):
        from compenv import identification

        return getattr(identification, name)
    raise AttributeError(f"module 'compenv' has no attribute {name!r}")


register_envs()
