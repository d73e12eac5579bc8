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

Each agent ``kind`` is an agent's command line (:data:`DRIVERS`): how it trains, adapts and where
its run folder keeps its reports. The suite never imports an agent: jobs run its CLI as a process.
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from compenv._checks import did_you_mean
from compenv.tasks.catalog import get_task
from compenv.tasks.splits import Split, SplitError, available_splits, load_split

#: where ``compenv experiment NAME`` looks for NAME.yaml (the repository's experiments/ folder)
EXPERIMENTS_DIR = Path(__file__).resolve().parents[2] / "experiments"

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
AGENT_KEYS = ("kind", "preset", "set", "adapt", "device", "resources", "label")


class ExperimentError(ValueError):
    """An experiment file that cannot run; the message names the file, the bad value and what is allowed."""


def _hint(word: str, allowed: Any) -> str:
    return did_you_mean(word, allowed, n=1)


def _check_keys(where: str, mapping: Any, allowed: tuple[str, ...], source: str) -> dict[str, Any]:
    if mapping is None:
        return {}
    if not isinstance(mapping, Mapping):
        raise ExperimentError(f"{source}: {where} must be a mapping, got {mapping!r}")
    for key in mapping:
        if key not in allowed:
            raise ExperimentError(
                f"{source}: unknown key {key!r} in {where}{_hint(key, allowed)}; allowed: {', '.join(allowed)}"
            )
    return dict(mapping)


def _int(source: str, where: str, value: Any, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ExperimentError(f"{source}: {where} must be an integer >= {minimum}, got {value!r}")
    return value


def _number(source: str, where: str, value: Any, minimum: float, strict: bool) -> float:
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


# ---------------------------------------------------------------------------------- agents' CLIs
def _agents_package() -> Path | None:
    """The folder of the installed ``agents`` package (found, not imported), or None."""
    try:
        spec = importlib.util.find_spec("agents")
    except (ImportError, ValueError):
        return None
    if spec is None or not spec.submodule_search_locations:
        return None
    return Path(next(iter(spec.submodule_search_locations)))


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


class Driver:
    """An agent's command line: the arguments of its training and adaptation jobs."""

    kind = ""
    module = ""
    families: tuple[str, ...] = ()
    adapt_modes: tuple[str, ...] = ()
    #: config keys the experiment file sets (an agent's ``set:`` may not)
    reserved: tuple[str, ...] = ()

    def _preset_file(self) -> dict[str, Any]:
        root = _agents_package()
        path = root / self.kind / "presets.yaml" if root else None
        if path is None or not path.exists():
            raise ExperimentError(
                f"agent kind {self.kind!r} is not installed (no agents/{self.kind}/presets.yaml); "
                "install the agents: pip install -e '.[agents]'"
            )
        return yaml.safe_load(path.read_text()) or {}

    def presets(self) -> list[str]:
        return list(self._preset_file())

    def preset_chain(self, preset: str) -> list[dict[str, Any]]:
        """The preset's entry and those of its ``base:`` chain, as written: part of a job's config digest,
        so that a changed preset makes new jobs (a run of the old values would not resume under the new)."""
        presets, chain, name = self._preset_file(), [], preset
        while name is not None and name in presets and len(chain) < 20:
            entry = presets[name] or {}
            chain.append(entry)
            name = entry.get("base") if isinstance(entry, dict) else None
        return chain

    def train_overrides(self, exp: Experiment, agent: AgentSpec, seed: int) -> list[str]:
        raise NotImplementedError

    def train_argv(self, exp: Experiment, agent: AgentSpec, seed: int, out: str) -> list[str]:
        raise NotImplementedError

    def adapt_argv(self, exp: Experiment, agent: AgentSpec, run: str, task: str, out: str) -> list[str]:
        raise NotImplementedError

    def check_code(self) -> str:
        """Python code that loads a config: ``PRESET`` and ``OVERRIDES`` are given; raises on a bad one."""
        raise NotImplementedError


def _sets(pairs: list[str]) -> list[str]:
    return [a for pair in pairs for a in ("--set", pair)]


def _flow(value: Any) -> str:
    """A value as one-line YAML, for ``--set key=VALUE`` and ``--env key=VALUE``."""
    return yaml.safe_dump(value, default_flow_style=True, width=10**6).strip().removesuffix("...").strip()


class WM3CDriver(Driver):
    kind = "wm3c"
    module = "agents.wm3c.cli"
    families = ("metaworld", "synthetic")
    adapt_modes = ("dynamics", "full")
    reserved = ("seed", "steps", "eval_every", "eval_episodes_per_task", "eval_seed", "device")

    def train_overrides(self, exp, agent, seed):
        t = exp.train
        return [
            *agent.overrides,
            # wm3c train evaluates only periodically: eval_every 0 ("at the end only") is one period of all steps
            f"eval_every={t['eval_every'] or t['steps']}",
            f"eval_episodes_per_task={t['eval_episodes']}",
            f"eval_seed={t['eval_seed']}",
        ]

    def train_argv(self, exp, agent, seed, out):
        argv = ["-m", self.module, "train", "--split", exp.split_arg, "--preset", agent.preset, "--seed", str(seed)]
        argv += ["--steps", str(exp.train["steps"]), "--out", out, "--threads", "1", "--no-progress"]
        argv += ["--device", agent.device]
        if exp.train_tasks is not None:
            argv += ["--tasks", ",".join(exp.train_tasks)]
        for key, value in exp.env.items():
            argv += ["--env", f"{key}={_flow(value)}"]
        return argv + _sets(self.train_overrides(exp, agent, seed))

    def adapt_argv(self, exp, agent, run, task, out):
        a = exp.adapt
        argv = ["-m", self.module, "adapt-all", "--checkpoint", run, "--tasks", task, "--budgets"]
        argv += [str(b) for b in a["budgets"]]
        argv += ["--episodes", str(a["episodes"]), "--seed", str(a["eval_seed"]), "--out", out, "--threads", "1"]
        argv += ["--device", "cpu" if agent.device == "auto" and agent.adapt_resources.gpus == 0 else agent.device]
        return argv + (["--full"] if agent.adapt == "full" else [])

    def check_code(self):
        return "from agents.wm3c.config import load_wm3c_config\nload_wm3c_config(PRESET, OVERRIDES)\n"


class MTSACDriver(Driver):
    kind = "mtsac"
    module = "agents.mtsac.cli"
    families = ("metaworld",)
    adapt_modes = ("full",)
    reserved = (
        "seed",
        "steps",
        "split",
        "train_tasks",
        "test_tasks",
        "eval_every",
        "eval_episodes",
        "final_eval_episodes",
        "eval_seed",
        "torch_threads",
    )
    #: experiment ``env:`` keys and the config keys they set (MT-SAC takes its env settings from its config)
    env_keys = {"obs_mode": "obs_mode", "size": "size", "action_repeat": "action_repeat"}

    def train_overrides(self, exp, agent, seed):
        t = exp.train
        env = [f"{self.env_keys[k]}={_flow(v)}" for k, v in exp.env.items()]
        return [
            *env,
            *agent.overrides,
            f"seed={seed}",
            f"train_tasks={_flow(list(exp.train_tasks or exp.split.train))}",
            f"test_tasks={_flow(list(exp.test_tasks or exp.split.test))}",
            f"eval_every={t['eval_every']}",
            f"eval_episodes={t['eval_episodes']}",
            f"final_eval_episodes={t['eval_episodes']}",
            f"eval_seed={t['eval_seed']}",
            "torch_threads=1",
        ]

    def train_argv(self, exp, agent, seed, out):
        argv = ["-m", self.module, "train", "--split", exp.split_arg, "--preset", agent.preset]
        argv += ["--steps", str(exp.train["steps"]), "--out", out]
        return argv + _sets(self.train_overrides(exp, agent, seed))

    def adapt_argv(self, exp, agent, run, task, out):
        a = exp.adapt
        argv = ["-m", self.module, "adapt", "--checkpoint", run, "--task", task, "--steps", str(a["budgets"][-1])]
        argv += ["--budgets", *(str(b) for b in a["budgets"])]
        return argv + ["--episodes", str(a["episodes"]), "--seed", str(a["eval_seed"]), "--out", out]

    def check_code(self):
        return (
            "from agents.common import load_config\nfrom agents.mtsac.config import MTSACConfig, PRESETS_FILE\n"
            "load_config(MTSACConfig, PRESETS_FILE, PRESET, OVERRIDES)\n"
        )


DRIVERS: dict[str, Driver] = {d.kind: d for d in (WM3CDriver(), MTSACDriver())}


# ---------------------------------------------------------------------------------- the file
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

    def driver(self, agent: str) -> Driver:
        return DRIVERS[self.agents[agent].kind]


def find_experiment(name_or_path: str | os.PathLike) -> Path:
    """An experiment file: a path, or the name of one in experiments/ (``cpu`` -> experiments/cpu.yaml)."""
    path = Path(name_or_path)
    if path.is_file():
        return path
    shipped = sorted(p.stem for p in EXPERIMENTS_DIR.glob("*.yaml")) if EXPERIMENTS_DIR.is_dir() else []
    if str(name_or_path) in shipped:
        return EXPERIMENTS_DIR / f"{name_or_path}.yaml"
    raise ExperimentError(
        f"no experiment file {str(name_or_path)!r}{_hint(name_or_path, shipped)}: give a YAML file or the name of a "
        f"shipped one ({', '.join(shipped) or 'none found in ' + str(EXPERIMENTS_DIR)})"
    )


def _tasks(source: str, key: str, value: Any, allowed: tuple[str, ...], split: Split) -> list[str] | None:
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
                f"{source}: {key}: {task!r} is not a {phase} task of split {split.name!r}{_hint(task, allowed)}; "
                f"allowed: {', '.join(allowed)}"
            )
        if name in out:
            raise ExperimentError(f"{source}: {key}: {name!r} is listed twice")
        out.append(name)
    return out


def _resources(source: str, where: str, value: Any, default: Resources) -> Resources:
    value = _check_keys(where, value, RESOURCE_KEYS, source)
    cpus = _number(source, f"{where}.cpus", value.get("cpus", default.cpus), 0.0, strict=True)
    gpus = _number(source, f"{where}.gpus", value.get("gpus", default.gpus), 0.0, strict=False)
    return Resources(cpus, gpus)


def _overrides(source: str, where: str, value: Any) -> list[str]:
    if value is None:
        return []
    if isinstance(value, Mapping):
        return [f"{k}={_flow(v)}" for k, v in value.items()]
    if isinstance(value, list) and all(isinstance(v, str) and "=" in v for v in value):
        return list(value)
    raise ExperimentError(f"{source}: {where} must be a mapping {{key: value}} or a list of 'key=value', got {value!r}")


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
    raw = _check_keys("the file", raw, TOP_KEYS, source)
    for key in ("split", "seeds", "train", "agents"):
        if key not in raw:
            raise ExperimentError(f"{source}: missing key {key!r} (required: split, seeds, train, agents)")
    split_arg = str(raw["split"])
    if split_arg not in available_splits() and not Path(split_arg).exists() and (path.parent / split_arg).exists():
        split_arg = str((path.parent / split_arg).resolve())
    try:
        split = load_split(split_arg)
    except (SplitError, FileNotFoundError, ValueError) as err:
        raise ExperimentError(
            f"{source}: split {raw['split']!r}: {err} (shipped splits: {', '.join(available_splits())})"
        ) from None
    train_tasks = _tasks(source, "train_tasks", raw.get("train_tasks"), split.train, split)
    test_tasks = _tasks(source, "test_tasks", raw.get("test_tasks"), split.test, split)
    env = raw.get("env") or {}
    if not isinstance(env, Mapping):
        raise ExperimentError(f"{source}: env must be a mapping of environment settings, got {env!r}")
    seeds = raw["seeds"]
    if not isinstance(seeds, list) or not seeds:
        raise ExperimentError(f"{source}: seeds must be a non-empty list of integers >= 0, got {seeds!r}")
    seeds = [_int(source, "seeds[]", s, 0) for s in seeds]
    if len(set(seeds)) != len(seeds):
        raise ExperimentError(f"{source}: seeds has a seed twice: {seeds}")
    train = _check_keys("train", raw["train"], TRAIN_KEYS, source)
    if "steps" not in train:
        raise ExperimentError(f"{source}: train.steps is required (environment steps over all train tasks)")
    train = {
        "steps": _int(source, "train.steps", train["steps"], 1),
        "eval_every": _int(source, "train.eval_every", train.get("eval_every", 0), 0),
        "eval_episodes": _int(source, "train.eval_episodes", train.get("eval_episodes", 10), 1),
        "eval_seed": _int(source, "train.eval_seed", train.get("eval_seed", 0), 0),
    }
    if train["eval_every"] > train["steps"]:
        raise ExperimentError(
            f"{source}: train.eval_every ({train['eval_every']}) is above train.steps ({train['steps']}): "
            "give 0 (evaluate at the end only) or at most train.steps"
        )
    adapt = None
    if raw.get("adapt") is not None:
        a = _check_keys("adapt", raw["adapt"], ADAPT_KEYS, source)
        budgets = a.get("budgets")
        if not isinstance(budgets, list) or not budgets:
            raise ExperimentError(f"{source}: adapt.budgets must be a list of env-step budgets, got {budgets!r}")
        budgets = [_int(source, "adapt.budgets[]", b, 0) for b in budgets]
        if budgets != sorted(set(budgets)) or budgets[-1] < 1:
            raise ExperimentError(
                f"{source}: adapt.budgets must be strictly increasing with the last >= 1, got {budgets}"
            )
        adapt = {
            "budgets": [0, *budgets] if budgets[0] != 0 else budgets,
            "episodes": _int(source, "adapt.episodes", a.get("episodes", 10), 1),
            "eval_seed": _int(source, "adapt.eval_seed", a.get("eval_seed", 0), 0),
        }
    res = _check_keys("resources", raw.get("resources"), ("train", "adapt"), source)
    train_res = _resources(source, "resources.train", res.get("train"), Resources())
    adapt_res = _resources(source, "resources.adapt", res.get("adapt"), Resources())
    retries = _int(source, "retries", raw.get("retries", 2), 0)
    agents_raw = raw["agents"]
    if not isinstance(agents_raw, Mapping) or not agents_raw:
        raise ExperimentError(f"{source}: agents must be a mapping of agent names to their settings")
    agents: dict[str, AgentSpec] = {}
    for name, a in agents_raw.items():
        where = f"agents.{name}"
        a = _check_keys(where, a, AGENT_KEYS, source)
        kind = a.get("kind")
        if kind not in DRIVERS:
            raise ExperimentError(
                f"{source}: {where}.kind: unknown agent kind {kind!r}{_hint(kind, DRIVERS)}; "
                f"allowed: {', '.join(DRIVERS)}"
            )
        driver = DRIVERS[kind]
        if split.family not in driver.families:
            raise ExperimentError(
                f"{source}: {where}: agent kind {kind!r} runs on families {', '.join(driver.families)}; split "
                f"{split.name!r} is of family {split.family!r}"
            )
        presets = driver.presets()
        preset = a.get("preset")
        if preset not in presets:
            raise ExperimentError(
                f"{source}: {where}.preset: unknown {kind} preset {preset!r}{_hint(preset, presets)}; "
                f"allowed: {', '.join(presets)}"
            )
        overrides = _overrides(source, f"{where}.set", a.get("set"))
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
        if kind == "mtsac":
            bad = [k for k in env if k not in MTSACDriver.env_keys]
            if bad:
                raise ExperimentError(
                    f"{source}: env: MT-SAC takes only the env settings {', '.join(MTSACDriver.env_keys)}; got {bad}"
                )
        ares = _check_keys(f"{where}.resources", a.get("resources"), ("train", "adapt"), source)
        tr = _resources(source, f"{where}.resources.train", ares.get("train"), train_res)
        ad = _resources(source, f"{where}.resources.adapt", ares.get("adapt"), adapt_res)
        device = a.get("device", "cpu" if tr.gpus == 0 else "cuda")
        if device not in ("cpu", "cuda", "auto"):
            raise ExperimentError(f"{source}: {where}.device must be cpu, cuda or auto, got {device!r}")
        agents[str(name)] = AgentSpec(str(name), kind, str(preset), tuple(overrides), mode, device, tr, ad)
    exp = Experiment(
        name=str(raw.get("name") or path.stem),
        source=source,
        split=split,
        split_arg=split_arg,
        train_tasks=train_tasks,
        test_tasks=test_tasks,
        env=dict(env),
        seeds=seeds,
        train=train,
        adapt=adapt,
        retries=retries,
        agents=agents,
        description=str(raw.get("description") or ""),
        raw=raw,
    )
    if adapt is not None:  # the kinds of the adapted test tasks must hold for the chosen train tasks
        exp.warnings = _coverage_warnings(split, list(train_tasks or split.train), exp.tested_tasks)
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


_CHECK = """
import json, sys
PRESET, OVERRIDES = json.loads(sys.argv[1])
{code}
"""


def check_agent_configs(exp: Experiment) -> None:
    """Load every agent's preset with its overrides through the agent's own config loader (a subprocess
    per agent, as the jobs run): an unknown key or bad value is an :class:`ExperimentError` now."""
    for agent in exp.agents.values():
        driver = DRIVERS[agent.kind]
        overrides = driver.train_overrides(exp, agent, exp.seeds[0])
        proc = subprocess.run(
            [sys.executable, "-c", _CHECK.format(code=driver.check_code()), json.dumps([agent.preset, overrides])],
            capture_output=True,
            text=True,
            timeout=300,
            env={**os.environ, "OMP_NUM_THREADS": "1"},
        )
        if proc.returncode != 0:
            last = (proc.stderr.strip().splitlines() or ["(no message)"])[-1]
            raise ExperimentError(
                f"{exp.source}: agents.{agent.name}: {agent.kind} preset {agent.preset!r} with overrides "
                f"{list(agent.overrides)}: {last}"
            )
