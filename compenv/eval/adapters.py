"""Adapters that bring other things under the agent protocol (:mod:`compenv.eval.agent_api`).

An agent is anything with ``act(obs, info) -> action``; its optional abilities are declared in
:mod:`compenv.eval.agent_api`. :func:`as_agent` turns a
plain callable, a Stable-Baselines3 model, the names ``"random"``/``"expert"``/``"planner"`` (or
``"planner:H"``, horizon ``H``), ``"constant:K"`` (CompSynth's action ``K`` at every step), a
``"PLUGIN:ARG"`` spec (an installed package's loader, see :data:`PLUGIN_GROUP`) or a
``"MODULE:FACTORY"`` spec into such an agent.
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Callable
from typing import Any

import numpy as np

from compenv.eval.agent_api import Agent

__all__ = ["Agent", "AgentSpecError", "BUILTIN_AGENTS", "PLUGIN_GROUP", "as_agent", "load_factory", "load_plugin"]

BUILTIN_AGENTS = ("random", "expert", "planner", "constant:K")
#: Entry-point group of agent plugins: a package declares ``NAME = "package.module:loader"`` in it,
#: and the spec ``"NAME:ARG"`` (e.g. ``"mtsac:runs/demo"``) becomes ``loader(ARG)``. The suite
#: finds agents this way without importing any of them.
PLUGIN_GROUP = "compenv.agents"


def agent_plugins() -> dict[str, Any]:
    """The installed agent plugins, ``{name: entry point}``."""
    from importlib.metadata import entry_points

    return {ep.name: ep for ep in entry_points(group=PLUGIN_GROUP)}


class AgentSpecError(ValueError):
    """An agent spec that names nothing usable, or whose factory failed."""


class CallableAgent:
    """A plain function as an agent: ``fn(obs)`` or ``fn(obs, info)`` returns the action."""

    def __init__(self, fn: Callable[..., Any]):
        self.fn = fn
        try:
            params = [
                p
                for p in inspect.signature(fn).parameters.values()
                if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD, p.VAR_POSITIONAL)
            ]
            self._with_info = len(params) >= 2 or any(p.kind == p.VAR_POSITIONAL for p in params)
        except (TypeError, ValueError):  # builtins without a signature
            self._with_info = False
        self.name = getattr(fn, "__qualname__", type(fn).__name__)

    def act(self, obs: Any, info: dict[str, Any]) -> np.ndarray:
        return self.fn(obs, info) if self._with_info else self.fn(obs)


class SB3Agent:
    """A Stable-Baselines3 model (anything with ``predict``) as an agent, deterministic by default."""

    def __init__(self, model: Any, deterministic: bool = True):
        self.model, self.deterministic = model, deterministic
        self.name = f"sb3:{type(model).__name__}"

    def act(self, obs: Any, info: dict[str, Any]) -> np.ndarray:
        action, _ = self.model.predict(obs, deterministic=self.deterministic)
        return action


def _is_sb3_model(obj: Any) -> bool:
    return hasattr(obj, "predict") and hasattr(obj, "policy") and not hasattr(obj, "act")


def load_plugin(spec: str) -> Any:
    """The agent of ``"PLUGIN:ARG"``: the plugin's loader called with ``ARG``, with clear errors."""
    name, _, arg = spec.partition(":")
    plugins = agent_plugins()
    if name not in plugins:
        known = ", ".join(sorted(plugins)) or "none installed"
        raise AgentSpecError(f"agent spec {spec!r}: no agent plugin {name!r} (plugins: {known})")
    try:
        loader = plugins[name].load()
    except Exception as err:
        raise AgentSpecError(f"agent spec {spec!r}: cannot load plugin {name!r} ({type(err).__name__}: {err})") from err
    try:
        return loader(arg)
    except Exception as err:
        raise AgentSpecError(f"agent spec {spec!r}: plugin {name!r} raised {type(err).__name__}: {err}") from err


def load_factory(spec: str, **kwargs: Any) -> Any:
    """Import ``MODULE:FACTORY`` and call the factory (with ``kwargs``), with clear errors."""
    module_name, _, attr = spec.partition(":")
    if not module_name or not attr:
        plugins = ", ".join(f"{p}:ARG" for p in sorted(agent_plugins()))
        allowed = ", ".join(BUILTIN_AGENTS) + (f", {plugins}" if plugins else "")
        raise AgentSpecError(f"agent spec {spec!r} is not one of {allowed} and not of the form MODULE:FACTORY")
    try:
        module = importlib.import_module(module_name)
    except ImportError as err:
        raise AgentSpecError(f"agent spec {spec!r}: cannot import module {module_name!r} ({err})") from err
    try:
        factory = getattr(module, attr)
    except AttributeError:
        public = sorted(n for n in dir(module) if not n.startswith("_") and callable(getattr(module, n)))
        raise AgentSpecError(
            f"agent spec {spec!r}: module {module_name!r} has no {attr!r}; its callables: {', '.join(public)}"
        ) from None
    try:
        return factory(**kwargs)
    except Exception as err:
        raise AgentSpecError(f"agent spec {spec!r}: the factory raised {type(err).__name__}: {err}") from err


def _planner(spec: str, env_kwargs: dict[str, Any] | None) -> Any:
    from compenv.reference import PlannerAgent

    _, _, horizon = spec.partition(":")
    if horizon and not horizon.isdigit():
        raise AgentSpecError(f"agent spec {spec!r}: the planner's horizon must be a positive int ('planner:4')")
    env_kwargs = env_kwargs or {}
    try:
        kwargs = {"horizon": int(horizon)} if horizon else {}
        return PlannerAgent(
            process_seed=env_kwargs.get("process_seed", 0), process_config=env_kwargs.get("process_config"), **kwargs
        )
    except ValueError as err:
        raise AgentSpecError(f"agent spec {spec!r}: {err}") from err


def _constant(spec: str) -> Any:
    from compenv.reference import ConstantAgent

    action = spec.partition(":")[2]
    try:
        return ConstantAgent(int(action) if action.isdigit() else action)
    except ValueError as err:
        raise AgentSpecError(f"agent spec {spec!r}: {err} ('constant:0', 'constant:1' or 'constant:2')") from err


def as_agent(obj: Any, seed: int | None = 0, env_kwargs: dict[str, Any] | None = None) -> Any:
    """An object following the agent protocol, from an agent, a callable, an SB3 model or a spec.

    ``env_kwargs`` are the evaluated envs' settings: the planner is built for their process.
    """
    if isinstance(obj, str):
        from compenv.reference import ExpertAgent, RandomAgent

        if obj == "random":
            return RandomAgent(seed=seed)
        if obj == "expert":
            return ExpertAgent()
        if obj == "planner" or obj.startswith("planner:"):
            return _planner(obj, env_kwargs)
        if obj.startswith("constant:"):
            return _constant(obj)
        if obj.partition(":")[0] in agent_plugins():
            return as_agent(load_plugin(obj), seed=seed)
        return as_agent(load_factory(obj), seed=seed)
    if _is_sb3_model(obj):
        return SB3Agent(obj)
    if isinstance(obj, Agent):
        return obj
    if callable(obj):
        return CallableAgent(obj)
    raise AgentSpecError(
        f"cannot use {type(obj).__name__} as an agent: give an object with act(obs, info), a callable, "
        f"a Stable-Baselines3 model, {' or '.join(repr(b) for b in BUILTIN_AGENTS)}, or 'MODULE:FACTORY'"
    )
