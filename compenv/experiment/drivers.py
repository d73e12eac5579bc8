"""The agents' drivers: how an experiment's jobs call each agent kind's command line.

Each agent ``kind`` is one :class:`Driver` (:data:`DRIVERS`): the arguments of its training and
adaptation jobs, the families and adaptation modes it supports, the config keys the experiment
sets for it, and its checks of an experiment file (:meth:`Driver.check`, and
:meth:`Driver.check_config`, which loads the agent's config through the agent's own loader in a
subprocess). The suite never imports an agent: jobs run its CLI as a process.
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import yaml

from compenv.experiment.schema import AgentSpec, Experiment, ExperimentError, flow

__all__ = ["DRIVERS", "Driver", "MTSACDriver", "WM3CDriver"]


def _agents_package() -> Path | None:
    """The folder of the installed ``agents`` package (found, not imported), or None."""
    try:
        spec = importlib.util.find_spec("agents")
    except (ImportError, ValueError):
        return None
    if spec is None or not spec.submodule_search_locations:
        return None
    return Path(next(iter(spec.submodule_search_locations)))


_CHECK = """
import json, sys
PRESET, OVERRIDES = json.loads(sys.argv[1])
{code}
"""


class Driver:
    """An agent's command line: the arguments of its training and adaptation jobs."""

    kind = ""
    module = ""
    families: tuple[str, ...] = ()
    adapt_modes: tuple[str, ...] = ()
    #: config keys the experiment file sets (an agent's ``set:`` may not)
    reserved: tuple[str, ...] = ()
    #: the values of the training command's ``--compile`` (empty: the agent has no such switch)
    compile_modes: tuple[str, ...] = ()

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

    def check(self, exp: Experiment, agent: AgentSpec) -> None:
        """This kind's checks of an experiment's settings for ``agent`` (an :class:`ExperimentError`)."""

    def check_config(self, exp: Experiment, agent: AgentSpec) -> None:
        """Load ``agent``'s preset with its overrides through the agent's own config loader (a subprocess,
        as the jobs run): an unknown key or bad value is an :class:`ExperimentError` now."""
        overrides = self.train_overrides(exp, agent, exp.seeds[0])
        proc = subprocess.run(
            [sys.executable, "-c", _CHECK.format(code=self.check_code()), json.dumps([agent.preset, overrides])],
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


def _sets(pairs: list[str]) -> list[str]:
    return [a for pair in pairs for a in ("--set", pair)]


class WM3CDriver(Driver):
    kind = "wm3c"
    module = "agents.wm3c.cli"
    families = ("metaworld", "synthetic")
    adapt_modes = ("dynamics", "full")
    reserved = ("seed", "steps", "eval_every", "eval_episodes_per_task", "eval_seed", "device")
    compile_modes = ("auto", "on", "off", "cudagraphs")  # wm3c train --compile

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
        if agent.compile != "auto":
            argv += ["--compile", agent.compile]
        if exp.train_tasks is not None:
            argv += ["--tasks", ",".join(exp.train_tasks)]
        for key, value in exp.env.items():
            argv += ["--env", f"{key}={flow(value)}"]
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
        env = [f"{self.env_keys[k]}={flow(v)}" for k, v in exp.env.items()]
        return [
            *env,
            *agent.overrides,
            f"seed={seed}",
            f"train_tasks={flow(list(exp.train_tasks or exp.split.train))}",
            f"test_tasks={flow(list(exp.test_tasks or exp.split.test))}",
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

    def check(self, exp, agent):
        bad = [k for k in exp.env if k not in self.env_keys]
        if bad:
            raise ExperimentError(
                f"{exp.source}: env: MT-SAC takes only the env settings {', '.join(self.env_keys)}; got {bad}"
            )


DRIVERS: dict[str, Driver] = {d.kind: d for d in (WM3CDriver(), MTSACDriver())}
