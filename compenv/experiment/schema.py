"""The experiment file's schema: its keys, the check of each value, and what a checked file holds.

:mod:`compenv.experiment.spec` reads a file into an :class:`Experiment` with these checks; each
error names the file, the key, the bad value and what is allowed (:class:`ExperimentError`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import yaml

from compenv._checks import did_you_mean
from compenv.tasks.catalog import get_task
from compenv.tasks.splits import Split

__all__ = [
    "ADAPT_KEYS",
    "AGENT_KEYS",
    "RESOURCE_KEYS",
    "TOP_KEYS",
    "TRAIN_KEYS",
    "AgentSpec",
    "Experiment",
    "ExperimentError",
    "Resources",
    "check_keys",
    "flow",
    "hint",
    "integer",
    "number",
    "read_overrides",
    "read_resources",
    "read_tasks",
]

TOP_KEYS = (
    "name",
    "description",
    "split",
    "train_tasks",
    "test_tasks",
    "env",
    "seeds",
    "train",
    "adapt",
    "resources",
    "retries",
    "agents",
)
TRAIN_KEYS = ("steps", "eval_every", "eval_episodes", "eval_seed")
ADAPT_KEYS = ("budgets", "episodes", "eval_seed")
RESOURCE_KEYS = ("cpus", "gpus")
AGENT_KEYS = ("kind", "preset", "set", "adapt", "device", "compile", "resources", "label")


class ExperimentError(ValueError):
    """An experiment file that cannot run; the message names the file, the bad value and what is allowed."""


def hint(word: str, allowed: Any) -> str:
    return did_you_mean(word, allowed, n=1)


def check_keys(where: str, mapping: Any, allowed: tuple[str, ...], source: str) -> dict[str, Any]:
    if mapping is None:
        return {}
    if not isinstance(mapping, Mapping):
        raise ExperimentError(f"{source}: {where} must be a mapping, got {mapping!r}")
    for key in mapping:
        if key not in allowed:
            raise ExperimentError(
                f"{source}: unknown key {key!r} in {where}{hint(key, allowed)}; allowed: {', '.join(allowed)}"
            )
    return dict(mapping)


def integer(source: str, where: str, value: Any, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ExperimentError(f"{source}: {where} must be an integer >= {minimum}, got {value!r}")
    return value


def number(source: str, where: str, value: Any, minimum: float, strict: bool) -> float:
    ok = (
        isinstance(value, (int, float))
        and not isinstance(value, bool)
        and (value > minimum if strict else value >= minimum)
    )
    if not ok:
        raise ExperimentError(
            f"{source}: {where} must be a number {'>' if strict else '>='} {minimum:g}, got {value!r}"
        )
    return float(value)


@dataclass(frozen=True)
class Resources:
    cpus: float = 1.0
    gpus: float = 0.0


@dataclass(frozen=True)
class AgentSpec:
    """One agent of the experiment: a name (its label in every output) and how its CLI is called."""

    name: str
    kind: str
    preset: str
    overrides: tuple[str, ...]
    adapt: str  # "dynamics" or "full"
    device: str
    train_resources: Resources
    adapt_resources: Resources
    #: the training command's ``--compile`` (kinds with ``Driver.compile_modes``); ``auto`` passes none
    compile: str = "auto"


def flow(value: Any) -> str:
    """A value as one-line YAML, for ``--set key=VALUE`` and ``--env key=VALUE``."""
    return yaml.safe_dump(value, default_flow_style=True, width=10**6).strip().removesuffix("...").strip()


@dataclass
class Experiment:
    """A validated experiment file (see the module's docstring)."""

    name: str
    source: str
    split: Split
    split_arg: str
    train_tasks: list[str] | None
    test_tasks: list[str] | None
    env: dict[str, Any]
    seeds: list[int]
    train: dict[str, Any]
    adapt: dict[str, Any] | None
    retries: int
    agents: dict[str, AgentSpec]
    description: str = ""
    raw: dict[str, Any] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)

    @property
    def tested_tasks(self) -> list[str]:
        return list(self.test_tasks if self.test_tasks is not None else self.split.test)


def read_tasks(source: str, key: str, value: Any, allowed: tuple[str, ...], split: Split) -> list[str] | None:
    if value is None:
        return None
    if not isinstance(value, list) or not value:
        raise ExperimentError(f"{source}: {key} must be a non-empty list of task names or null, got {value!r}")
    out = []
    for task in value:
        try:
            name = get_task(str(task)).name
        except (KeyError, ValueError):
            name = str(task)
        if name not in allowed:
            phase = key.removesuffix("_tasks")
            raise ExperimentError(
                f"{source}: {key}: {task!r} is not a {phase} task of split {split.name!r}{hint(task, allowed)}; "
                f"allowed: {', '.join(allowed)}"
            )
        if name in out:
            raise ExperimentError(f"{source}: {key}: {name!r} is listed twice")
        out.append(name)
    return out


def read_resources(source: str, where: str, value: Any, default: Resources) -> Resources:
    value = check_keys(where, value, RESOURCE_KEYS, source)
    cpus = number(source, f"{where}.cpus", value.get("cpus", default.cpus), 0.0, strict=True)
    gpus = number(source, f"{where}.gpus", value.get("gpus", default.gpus), 0.0, strict=False)
    return Resources(cpus, gpus)


def read_overrides(source: str, where: str, value: Any) -> list[str]:
    if value is None:
        return []
    if isinstance(value, Mapping):
        return [f"{k}={flow(v)}" for k, v in value.items()]
    if isinstance(value, list) and all(isinstance(v, str) and "=" in v for v in value):
        return list(value)
    raise ExperimentError(f"{source}: {where} must be a mapping {{key: value}} or a list of 'key=value', got {value!r}")
