"""The experiment file: which split, agents, seeds, budgets; validated whole before anything runs.

An experiment file is YAML (schema in docs/experiments.md)::

    split: wm3c                   # a split name or file
    train_tasks: null             # a subset of the split's train tasks (null: all)
    test_tasks: null              # a subset of its test tasks (null: all)
    env: {obs_mode: state}        # environment settings of every job
    seeds: [1, 2, 3]
    train: {steps: 5000000, eval_every: 100000, eval_episodes: 10}
    adapt: {budgets: [0, 50000, 250000], episodes: 10}   # omit: no adaptation
    resources: {train: {cpus: 1, gpus: 0}, adapt: {cpus: 1, gpus: 0}}
    retries: 2
    agents:
      wm3c: {kind: wm3c, preset: paper, adapt: dynamics}
      dreamerv3: {kind: wm3c, preset: paper, set: {factorized: false}, adapt: full}
      mtsac: {kind: mtsac, preset: paper, adapt: full}

This module reads and checks a file whole into an :class:`~compenv.experiment.schema.Experiment`
(the keys and their checks: :mod:`compenv.experiment.schema`). Each agent ``kind`` is an agent's
command line, driven by its :class:`~compenv.experiment.drivers.Driver` (:data:`DRIVERS`), which also
checks the file's settings for that kind. The suite never imports an agent: jobs run its CLI as a
process.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

from compenv.experiment.drivers import DRIVERS, Driver
from compenv.experiment.schema import (
    ADAPT_KEYS,
    AGENT_KEYS,
    TOP_KEYS,
    TRAIN_KEYS,
    AgentSpec,
    Experiment,
    ExperimentError,
    Resources,
    check_keys,
    hint,
    integer,
    read_overrides,
    read_resources,
    read_tasks,
)
from compenv.tasks.catalog import get_task
from compenv.tasks.splits import Split, SplitError, available_splits, load_split

__all__ = [
    "DRIVERS",
    "EXPERIMENTS_DIR",
    "Experiment",
    "ExperimentError",
    "check_agent_configs",
    "check_env_settings",
    "find_experiment",
    "load_experiment",
]

#: where ``compenv experiment NAME`` looks for NAME.yaml (the repository's experiments/ folder)
EXPERIMENTS_DIR = Path(__file__).resolve().parents[2] / "experiments"


def find_experiment(name_or_path: str | os.PathLike) -> Path:
    """An experiment file: a path, or the name of one in experiments/ (``cpu`` -> experiments/cpu.yaml)."""
    path = Path(name_or_path)
    if path.is_file():
        return path
    shipped = sorted(p.stem for p in EXPERIMENTS_DIR.glob("*.yaml")) if EXPERIMENTS_DIR.is_dir() else []
    if str(name_or_path) in shipped:
        return EXPERIMENTS_DIR / f"{name_or_path}.yaml"
    raise ExperimentError(
        f"no experiment file {str(name_or_path)!r}{hint(name_or_path, shipped)}: give a YAML file or the name of a "
        f"shipped one ({', '.join(shipped) or 'none found in ' + str(EXPERIMENTS_DIR)})"
    )


def _coverage_warnings(split: Split, train: list[str], tests: list[str]) -> list[str]:
    """Test tasks whose kind in the split no longer holds for the chosen train subset."""
    seen: dict[str, set[str]] = {}
    for t in train:
        for comp, tok in get_task(t).tokens.items():
            seen.setdefault(comp, set()).add(tok)
    out = []
    for t in tests:
        unseen = [f"{c}={tok}" for c, tok in get_task(t).tokens.items() if tok not in seen.get(c, set())]
        kind = split.kind(t)
        if (kind == "recombination" and unseen) or (kind == "novel" and len(unseen) != 1):
            out.append(
                f"test task {t!r} is labelled {kind} by split {split.name!r}, but of the chosen train tasks none has "
                f"{', '.join(unseen) or 'its novel token'}"
                if unseen
                else f"test task {t!r} is labelled novel, but the chosen train tasks have all its tokens"
            )
    return out


def _read_split(source: str, path: Path, raw: Mapping[str, Any]) -> tuple[Split, str]:
    """The file's split and the argument that names it to the agents' CLIs (a path beside the file too)."""
    split_arg = str(raw["split"])
    if split_arg not in available_splits() and not Path(split_arg).exists() and (path.parent / split_arg).exists():
        split_arg = str((path.parent / split_arg).resolve())
    try:
        return load_split(split_arg), split_arg
    except (SplitError, FileNotFoundError, ValueError) as err:
        raise ExperimentError(
            f"{source}: split {raw['split']!r}: {err} (shipped splits: {', '.join(available_splits())})"
        ) from None


def _read_seeds(source: str, seeds: Any) -> list[int]:
    if not isinstance(seeds, list) or not seeds:
        raise ExperimentError(f"{source}: seeds must be a non-empty list of integers >= 0, got {seeds!r}")
    seeds = [integer(source, "seeds[]", s, 0) for s in seeds]
    if len(set(seeds)) != len(seeds):
        raise ExperimentError(f"{source}: seeds has a seed twice: {seeds}")
    return seeds


def _read_train(source: str, value: Any) -> dict[str, Any]:
    train = check_keys("train", value, TRAIN_KEYS, source)
    if "steps" not in train:
        raise ExperimentError(f"{source}: train.steps is required (environment steps over all train tasks)")
    train = {
        "steps": integer(source, "train.steps", train["steps"], 1),
        "eval_every": integer(source, "train.eval_every", train.get("eval_every", 0), 0),
        "eval_episodes": integer(source, "train.eval_episodes", train.get("eval_episodes", 10), 1),
        "eval_seed": integer(source, "train.eval_seed", train.get("eval_seed", 0), 0),
    }
    if train["eval_every"] > train["steps"]:
        raise ExperimentError(
            f"{source}: train.eval_every ({train['eval_every']}) is above train.steps ({train['steps']}): "
            "give 0 (evaluate at the end only) or at most train.steps"
        )
    return train


def _read_adapt(source: str, value: Any) -> dict[str, Any] | None:
    if value is None:
        return None
    a = check_keys("adapt", value, ADAPT_KEYS, source)
    budgets = a.get("budgets")
    if not isinstance(budgets, list) or not budgets:
        raise ExperimentError(f"{source}: adapt.budgets must be a list of env-step budgets, got {budgets!r}")
    budgets = [integer(source, "adapt.budgets[]", b, 0) for b in budgets]
    if budgets != sorted(set(budgets)) or budgets[-1] < 1:
        raise ExperimentError(f"{source}: adapt.budgets must be strictly increasing with the last >= 1, got {budgets}")
    return {
        "budgets": [0, *budgets] if budgets[0] != 0 else budgets,
        "episodes": integer(source, "adapt.episodes", a.get("episodes", 10), 1),
        "eval_seed": integer(source, "adapt.eval_seed", a.get("eval_seed", 0), 0),
    }


def _read_agent(source: str, name: str, value: Any, split: Split, defaults: tuple[Resources, Resources]) -> AgentSpec:
    """One entry of ``agents:``, checked against its kind's driver."""
    where = f"agents.{name}"
    a = check_keys(where, value, AGENT_KEYS, source)
    kind = a.get("kind")
    if kind not in DRIVERS:
        raise ExperimentError(
            f"{source}: {where}.kind: unknown agent kind {kind!r}{hint(kind, DRIVERS)}; allowed: {', '.join(DRIVERS)}"
        )
    driver: Driver = DRIVERS[kind]
    if split.family not in driver.families:
        raise ExperimentError(
            f"{source}: {where}: agent kind {kind!r} runs on families {', '.join(driver.families)}; split "
            f"{split.name!r} is of family {split.family!r}"
        )
    presets = driver.presets()
    preset = a.get("preset")
    if preset not in presets:
        raise ExperimentError(
            f"{source}: {where}.preset: unknown {kind} preset {preset!r}{hint(preset, presets)}; "
            f"allowed: {', '.join(presets)}"
        )
    overrides = read_overrides(source, f"{where}.set", a.get("set"))
    for o in overrides:
        key = o.split("=", 1)[0].strip().split(".")[-1]
        if key in driver.reserved:
            raise ExperimentError(
                f"{source}: {where}.set: {key!r} is set by the experiment (seeds, train, adapt, test_tasks); "
                f"keys the experiment sets for {kind}: {', '.join(driver.reserved)}"
            )
    mode = a.get("adapt", "dynamics" if "dynamics" in driver.adapt_modes else "full")
    if mode not in driver.adapt_modes:
        raise ExperimentError(
            f"{source}: {where}.adapt: {kind} adapts by {', '.join(driver.adapt_modes)}, not {mode!r}"
        )
    ares = check_keys(f"{where}.resources", a.get("resources"), ("train", "adapt"), source)
    tr = read_resources(source, f"{where}.resources.train", ares.get("train"), defaults[0])
    ad = read_resources(source, f"{where}.resources.adapt", ares.get("adapt"), defaults[1])
    device = a.get("device", "cpu" if tr.gpus == 0 else "cuda")
    if device not in ("cpu", "cuda", "auto"):
        raise ExperimentError(f"{source}: {where}.device must be cpu, cuda or auto, got {device!r}")
    compile_mode = _compile(source, where, a, driver)
    return AgentSpec(str(name), kind, str(preset), tuple(overrides), mode, device, tr, ad, compile_mode)


def _compile(source: str, where: str, a: dict[str, Any], driver: Driver) -> str:
    """The agent's ``compile:``; YAML reads a bare ``on`` / ``off`` as true / false, taken as those words."""
    value = a.get("compile", "auto")
    value = {True: "on", False: "off"}.get(value, value) if isinstance(value, bool) else value
    if "compile" in a and not driver.compile_modes:
        raise ExperimentError(f"{source}: {where}.compile: agent kind {driver.kind!r} has no compile setting")
    if value != "auto" and value not in driver.compile_modes:
        raise ExperimentError(
            f"{source}: {where}.compile must be one of {', '.join(driver.compile_modes)}, got {value!r}"
        )
    return str(value)


def load_experiment(name_or_path: str | os.PathLike, check_configs: bool = True) -> Experiment:
    """Read and validate an experiment file whole: keys, split and tasks, agents, budgets, resources.

    With ``check_configs`` every agent's preset and overrides are also loaded by the agent's own config
    loader (in a subprocess, as jobs run), so that a bad key fails here and not in a job.
    """
    path = find_experiment(name_or_path)
    source = str(path)
    try:
        raw = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise ExperimentError(f"{source}: not valid YAML ({err})") from None
    raw = check_keys("the file", raw, TOP_KEYS, source)
    for key in ("split", "seeds", "train", "agents"):
        if key not in raw:
            raise ExperimentError(f"{source}: missing key {key!r} (required: split, seeds, train, agents)")
    split, split_arg = _read_split(source, path, raw)
    env = raw.get("env") or {}
    if not isinstance(env, Mapping):
        raise ExperimentError(f"{source}: env must be a mapping of environment settings, got {env!r}")
    res = check_keys("resources", raw.get("resources"), ("train", "adapt"), source)
    defaults = (
        read_resources(source, "resources.train", res.get("train"), Resources()),
        read_resources(source, "resources.adapt", res.get("adapt"), Resources()),
    )
    agents_raw = raw["agents"]
    if not isinstance(agents_raw, Mapping) or not agents_raw:
        raise ExperimentError(f"{source}: agents must be a mapping of agent names to their settings")
    exp = Experiment(
        name=str(raw.get("name") or path.stem),
        source=source,
        split=split,
        split_arg=split_arg,
        train_tasks=read_tasks(source, "train_tasks", raw.get("train_tasks"), split.train, split),
        test_tasks=read_tasks(source, "test_tasks", raw.get("test_tasks"), split.test, split),
        env=dict(env),
        seeds=_read_seeds(source, raw["seeds"]),
        train=_read_train(source, raw["train"]),
        adapt=_read_adapt(source, raw.get("adapt")),
        retries=integer(source, "retries", raw.get("retries", 2), 0),
        agents={str(n): _read_agent(source, str(n), a, split, defaults) for n, a in agents_raw.items()},
        description=str(raw.get("description") or ""),
        raw=raw,
    )
    for agent in exp.agents.values():
        DRIVERS[agent.kind].check(exp, agent)
    if exp.adapt is not None:  # the kinds of the adapted test tasks must hold for the chosen train tasks
        exp.warnings = _coverage_warnings(split, list(exp.train_tasks or split.train), exp.tested_tasks)
    if check_configs:
        check_env_settings(exp)
        check_agent_configs(exp)
    return exp


def check_env_settings(exp: Experiment) -> None:
    """Make one environment of the first train task with the file's ``env`` settings: a bad setting is an
    :class:`ExperimentError` now, not a failed job."""
    from compenv.registration import make

    task = (exp.train_tasks or list(exp.split.train))[0]
    try:
        make(task, **exp.env).close()
    except Exception as err:  # noqa: BLE001 - any failure to make the env is the file's error
        raise ExperimentError(f"{exp.source}: env {exp.env}: cannot make task {task!r} with it: {err}") from None


def check_agent_configs(exp: Experiment) -> None:
    """Load every agent's preset with its overrides through the agent's own config loader (a subprocess
    per agent, as the jobs run): an unknown key or bad value is an :class:`ExperimentError` now."""
    for agent in exp.agents.values():
        DRIVERS[agent.kind].check_config(exp, agent)
