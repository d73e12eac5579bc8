"""What an agent may offer the evaluation, declared once: the required ``act`` and each optional ability.

An agent is any object with ``act(obs, info) -> action`` (:class:`Agent`). Each optional ability
is a typed :class:`~typing.Protocol` of its own, and the evaluation asks about an agent only
through the functions below (never by ``getattr`` of its own), so this module is the whole
contract (``docs/protocol.md``, "What an agent is"):

- :class:`Resettable`: ``reset(task)`` at each episode start (the task's tokens, never an index);
  a resettable agent is stateful, so every task gets a copy (:func:`per_env_copies`);
- :class:`Cloneable`: ``clone()``, a copy that acts as the original would from here on: it may be
  copied into worker processes (it must then pickle);
- :class:`BatchActing`: ``start_batch(tasks)`` and ``act_batch(obs, infos)``: one call per step
  for all the tasks side by side;
- :class:`Adaptable`: ``adapt(task, env, steps)``, the adaptation protocol's learning;
- :class:`Privileged`: ``privileged = True``: it reads the true state (the expert, the planner);
- :class:`Identified`: ``run_id`` (the training run it came from) and ``describe()`` or ``name``
  (the stamp's one-line description), and optionally ``fingerprint`` (:mod:`compenv.eval.identity`);
- :class:`SpaceChecked`: ``check_spaces(observation_space, action_space, env_kwargs)``: refuses envs
  of other spaces than it was trained on, before any episode.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np

from compenv.tasks.catalog import TaskSpec


@runtime_checkable
class Agent(Protocol):
    """What the evaluation loop needs from every agent."""

    def act(self, obs: Any, info: dict[str, Any]) -> np.ndarray: ...


@runtime_checkable
class Resettable(Protocol):
    """An agent told when an episode of a task starts (it may read the task's tokens)."""

    def reset(self, task: TaskSpec) -> None: ...


@runtime_checkable
class Cloneable(Protocol):
    """An agent that says it can be copied: ``clone()`` returns one that acts as it would from here on."""

    def clone(self) -> Any: ...


@runtime_checkable
class BatchActing(Protocol):
    """An agent that acts for the envs side by side in one call per step."""

    def start_batch(self, tasks: Sequence[TaskSpec]) -> None: ...

    def act_batch(self, obs: Any, infos: list[dict[str, Any]]) -> np.ndarray: ...


@runtime_checkable
class Adaptable(Protocol):
    """An agent that learns on a test task: ``steps`` environment steps in ``env`` (a fresh env of ``task``)."""

    def adapt(self, task: TaskSpec, env: Any, steps: int) -> None: ...


@runtime_checkable
class Privileged(Protocol):
    """An agent that reads the true state from its info (``privileged = True``)."""

    privileged: bool


@runtime_checkable
class Identified(Protocol):
    """An agent that names its training run (``run_id``: several runs' reports merge, paired)."""

    run_id: str


@runtime_checkable
class SpaceChecked(Protocol):
    """An agent trained on given spaces (a Stable-Baselines3 model) that refuses envs of other spaces."""

    def check_spaces(self, observation_space: Any, action_space: Any, env_kwargs: dict[str, Any]) -> None: ...


def _has_method(agent: Any, name: str) -> bool:
    return callable(getattr(agent, name, None))


def is_resettable(agent: Any) -> bool:
    """Whether ``agent`` has ``reset(task)`` (:class:`Resettable`)."""
    return _has_method(agent, "reset")


def copyable(agent: Any) -> bool:
    """Whether ``agent`` says it can be copied into worker processes: a ``clone()`` method (:class:`Cloneable`;
    it must then pickle). The random, expert and planner reference agents have one; so do MT-SAC's and WM3C's."""
    return _has_method(agent, "clone")


def acts_batched(agent: Any) -> bool:
    """Whether ``agent`` has the batched interface (:class:`BatchActing`): ``start_batch(tasks)`` when the envs
    side by side start an episode together, then ``act_batch(obs, infos) -> actions`` once per step, with ``obs``
    stacked over the envs (as the vector env gives it) and ``infos`` a list of each env's info."""
    return _has_method(agent, "start_batch") and _has_method(agent, "act_batch")


def can_adapt(agent: Any) -> bool:
    """Whether ``agent`` has ``adapt(task, env, steps)`` (:class:`Adaptable`)."""
    return _has_method(agent, "adapt")


def is_privileged(agent: Any) -> bool:
    """Whether ``agent`` reads the true state (``agent.privileged``: the scripted expert, the planner)."""
    return bool(getattr(agent, "privileged", False))


def run_id(agent: Any) -> str | None:
    """The training run ``agent`` comes from (its ``run_id``), or ``None``."""
    value = getattr(agent, "run_id", None)
    return None if value is None else str(value)


def describe(agent: Any) -> str:
    """A one-line description of an agent for the report stamp: its ``describe()``, its ``name``, or its class."""
    if _has_method(agent, "describe"):
        return str(agent.describe())
    name = getattr(agent, "name", None)
    return str(name) if name else f"{type(agent).__module__}.{type(agent).__qualname__}"


def check_spaces(agent: Any, observation_space: Any, action_space: Any, env_kwargs: dict[str, Any]) -> None:
    """Let an agent that knows its spaces (:class:`SpaceChecked`) refuse the envs' before any episode."""
    if _has_method(agent, "check_spaces"):
        agent.check_spaces(observation_space, action_space, env_kwargs)


def copy_of(agent: Any) -> Any:
    """A copy of ``agent`` that acts as it would from here on: its ``clone()``, else a deep copy."""
    return agent.clone() if copyable(agent) else copy.deepcopy(agent)


def per_env_copies(agent: Any, n: int) -> list[Any]:
    """One agent per parallel environment: stateful agents (with ``reset``) are copied.

    They are copied even for one environment, so that evaluating never changes the caller's agent
    and every task starts from the agent as given, whatever ``num_envs`` groups it with.
    """
    if not is_resettable(agent):
        return [agent] * n
    return [copy_of(agent) for _ in range(n)]


def start_episode(agent: Any, task: TaskSpec) -> None:
    """Tell the agent a new episode of ``task`` starts, if it wants to know."""
    if is_resettable(agent):
        agent.reset(task)
