"""Vectorized environments over the tasks of a split: one sub-environment per task."""

from __future__ import annotations

from collections.abc import Sequence
from functools import partial
from typing import Any

import gymnasium as gym

from compenv.tasks.catalog import TaskSpec, get_task
from compenv.tasks.splits import Split, load_split

VECTORIZATION_MODES = ("sync", "async")


def _make_task_env(env_id: str, **env_kwargs: Any) -> gym.Env:
    """``gym.make`` from a module that registers the ids when a spawned worker unpickles it."""
    return gym.make(env_id, **env_kwargs)


def make_task_vec(
    tasks: Sequence[str | TaskSpec],
    vectorization_mode: str = "sync",
    vector_kwargs: dict[str, Any] | None = None,
    **env_kwargs: Any,
) -> gym.vector.VectorEnv:
    """A vector env with one sub-environment per task, in the given order.

    ``"async"`` runs each task in its own process, started with the ``"spawn"`` method unless
    ``vector_kwargs`` says otherwise (each creates its own GL context there); ``vector_kwargs``
    go to Gymnasium's ``SyncVectorEnv``/``AsyncVectorEnv``, ``env_kwargs`` to every sub-environment.
    The task of sub-env ``i`` is ``vec.task_specs[i]``.
    """
    if vectorization_mode not in VECTORIZATION_MODES:
        raise ValueError(
            f"unknown vectorization_mode {vectorization_mode!r}; allowed: {', '.join(VECTORIZATION_MODES)}"
        )
    specs = [get_task(t) for t in tasks]
    if not specs:
        raise ValueError("no tasks to make a vector env of")
    env_fns = [partial(_make_task_env, spec.env_id, **env_kwargs) for spec in specs]
    options = dict(vector_kwargs or {})
    if vectorization_mode == "async":
        # a forked worker inherits the parent's OpenGL driver state (llvmpipe's threads do not
        # survive a fork, so a worker can hang once the parent has rendered): start fresh ones
        options.setdefault("context", "spawn")
        vec = gym.vector.AsyncVectorEnv(env_fns, **options)
    else:
        vec = gym.vector.SyncVectorEnv(env_fns, **options)
    vec.task_specs = tuple(specs)
    return vec


def make_split_vec(
    split: str | Split,
    phase: str = "train",
    vectorization_mode: str = "sync",
    vector_kwargs: dict[str, Any] | None = None,
    **env_kwargs: Any,
) -> gym.vector.VectorEnv:
    """A vector env with one sub-environment per task of ``split``'s ``phase``, in split order.

    See :func:`make_task_vec` for the modes and keyword arguments.
    """
    specs = load_split(split).tasks(phase)
    return make_task_vec(specs, vectorization_mode, vector_kwargs, **env_kwargs)
