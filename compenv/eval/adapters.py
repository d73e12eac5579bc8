"""Adapters that bring other things under the agent protocol (:mod:`compenv.eval.agent_api`).

An agent is anything with ``act(obs, info) -> action``; its optional abilities are declared in
:mod:`compenv.eval.agent_api`. :func:`as_agent` turns a
plain callable, a Stable-Baselines3 model, the names ``"random"``/``"expert"``/``"planner"`` (or
``"planner:H"``, horizon ``H``), ``"constant:K"`` (CompSynth's action ``K`` at every step), a
``"PLUGIN:ARG"`` spec (an installed package's loader, see :data:`PLUGIN_GROUP`), a
``"sb3:ALGO:MODEL.zip"`` spec (a saved Stable-Baselines3 model), or a ``"MODULE:NAME"`` or
``"path/to/file.py:NAME"`` spec (a class, factory, function agent or instance) into such an agent.
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from compenv._checks import did_you_mean
from compenv.eval.agent_api import Agent

__all__ = [
    "Agent",
    "AgentSpecError",
    "BUILTIN_AGENTS",
    "PLUGIN_GROUP",
    "SB3_ALGOS",
    "as_agent",
    "build_agent",
    "load_factory",
    "load_plugin",
    "load_sb3",
]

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

    def __init__(self, model: Any, deterministic: bool = True, source: str | os.PathLike | None = None):
        self.model, self.deterministic = model, deterministic
        self.name = f"sb3:{type(model).__name__}"
        #: the .zip the model was loaded from (its digest is the agent's fingerprint), if any
        self.source = None if source is None else Path(source)

    def check_spaces(self, observation_space: Any, action_space: Any, env_kwargs: dict[str, Any]) -> None:
        """Refuse, before any episode, a model whose spaces are not the env's, saying which ``--env`` fits."""
        from compenv.eval.spaces import check_model_spaces

        check_model_spaces(self.name, self.model, observation_space, action_space, env_kwargs)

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


def _import_file(path: str, spec: str) -> Any:
    """The module of a ``.py`` file, imported under its file name with its folder first on ``sys.path``
    (so that its own imports of files beside it work, and worker processes can import it again)."""
    file = Path(path).expanduser()
    if not file.is_file():
        where = "is a folder" if file.is_dir() else "does not exist"
        raise AgentSpecError(f"agent spec {spec!r}: the file {path!r} {where}; give FILE.py:NAME with an existing file")
    file = file.resolve()
    name = file.stem
    if not name.isidentifier():
        raise AgentSpecError(
            f"agent spec {spec!r}: {file.name!r} is not a Python module name (rename it, e.g. my_agent.py)"
        )
    loaded = sys.modules.get(name)
    if loaded is not None:
        if getattr(loaded, "__file__", None) and Path(loaded.__file__).resolve() == file:
            return loaded
        raise AgentSpecError(
            f"agent spec {spec!r}: a module named {name!r} is imported already "
            f"(from {getattr(loaded, '__file__', '?')}); rename the file"
        )
    folder = str(file.parent)
    if folder not in sys.path:
        sys.path.insert(0, folder)
    module_spec = importlib.util.spec_from_file_location(name, file)
    module = importlib.util.module_from_spec(module_spec)
    sys.modules[name] = module
    try:
        module_spec.loader.exec_module(module)
    except Exception as err:
        del sys.modules[name]
        raise AgentSpecError(
            f"agent spec {spec!r}: importing {str(file)!r} raised {type(err).__name__}: {err}"
        ) from err
    return module


def _import_module(module_name: str, spec: str) -> Any:
    """``module_name`` imported, the current folder searched last (as ``python -m`` does, first)."""
    here = os.getcwd()
    if here not in sys.path and "" not in sys.path:
        sys.path.append(here)
    try:
        return importlib.import_module(module_name)
    except ImportError as err:
        hint = ""
        if module_name.endswith(".py") or "/" in module_name:
            hint = "; a file is given as path/to/file.py:NAME"
        raise AgentSpecError(f"agent spec {spec!r}: cannot import module {module_name!r} ({err}){hint}") from err


def _required_params(fn: Callable[..., Any]) -> tuple[list[str], set[str] | None]:
    """The parameters ``fn`` needs, and those it accepts by keyword (``None``: any, it has ``**kwargs``)."""
    try:
        params = list(inspect.signature(fn).parameters.values())
    except (TypeError, ValueError):
        return [], None
    required = [p.name for p in params if p.default is p.empty and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)]
    if any(p.kind == p.VAR_KEYWORD for p in params):
        return required, None
    return required, {p.name for p in params if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)}


def _check_args(target: Callable[..., Any], kwargs: dict[str, Any], spec: str, what: str) -> None:
    """Refuse arguments ``target`` does not take, and missing ones, naming them and what it takes."""
    required, accepted = _required_params(target)
    if accepted is not None:
        unknown = sorted(set(kwargs) - accepted)
        if unknown:
            takes = ", ".join(sorted(accepted)) or "no arguments"
            raise AgentSpecError(
                f"agent spec {spec!r}: {what} takes no argument {', '.join(map(repr, unknown))} "
                f"(--agent-arg); it takes: {takes}"
            )
    missing = [n for n in required if n not in kwargs]
    if missing:
        raise AgentSpecError(
            f"agent spec {spec!r}: {what} needs the argument{'s' * (len(missing) > 1)} {', '.join(missing)}: "
            f"give --agent-arg {missing[0]}=VALUE"
        )


def _is_agent_function(fn: Callable[..., Any], kwargs: dict[str, Any]) -> bool:
    """Whether a function is an agent itself (``fn(obs)``/``fn(obs, info)``) rather than a factory: it needs
    positional arguments that the factory arguments do not give."""
    required, _ = _required_params(fn)
    return bool([n for n in required if n not in kwargs]) and not kwargs


def build_agent(obj: Any, spec: str, kwargs: dict[str, Any]) -> Any:
    """What ``NAME`` of a spec makes: a class called with ``kwargs``, a factory function called with them, or
    an agent (an instance, an SB3 model, a function ``fn(obs[, info])``) as it is."""
    if inspect.isclass(obj):
        _check_args(obj, kwargs, spec, f"the class {obj.__qualname__}")
        try:
            return obj(**kwargs)
        except Exception as err:
            raise AgentSpecError(
                f"agent spec {spec!r}: {obj.__qualname__}() raised {type(err).__name__}: {err}"
            ) from err
    if isinstance(obj, Agent) or _is_sb3_model(obj):
        if kwargs:
            raise AgentSpecError(
                f"agent spec {spec!r} names an agent instance ({type(obj).__name__}); --agent-arg is for a class "
                f"or a factory function, got {', '.join(sorted(kwargs))}"
            )
        return obj
    if not callable(obj):
        raise AgentSpecError(
            f"agent spec {spec!r} names a {type(obj).__name__}, which is not an agent: give a class, a function "
            "returning an agent, a function fn(obs) or fn(obs, info), or an object with act(obs, info)"
        )
    if _is_agent_function(obj, kwargs):
        return obj
    _check_args(obj, kwargs, spec, f"the factory {getattr(obj, '__qualname__', type(obj).__name__)}")
    try:
        return obj(**kwargs)
    except Exception as err:
        raise AgentSpecError(f"agent spec {spec!r}: the factory raised {type(err).__name__}: {err}") from err


def split_spec(spec: str) -> tuple[str, str]:
    """``(MODULE or FILE.py, NAME)`` of a ``MODULE:NAME`` or ``path/to/file.py:NAME`` spec (a Windows drive's
    colon stays in the path)."""
    source, sep, attr = spec.rpartition(":")
    return (source, attr) if sep else (spec, "")


def load_factory(spec: str, **kwargs: Any) -> Any:
    """The agent of ``MODULE:NAME`` or ``path/to/file.py:NAME``, with clear errors.

    ``MODULE`` is imported with the current folder on the path; a file is imported with its folder
    first on the path. ``NAME`` may be a class (called with ``kwargs``), a factory function (called
    with ``kwargs``), a function agent ``fn(obs[, info])`` or an agent instance.
    """
    source, attr = split_spec(spec)
    if not source or not attr:
        plugins = ", ".join(f"{p}:ARG" for p in sorted(agent_plugins()))
        allowed = ", ".join(BUILTIN_AGENTS) + ", sb3:ALGO:MODEL.zip" + (f", {plugins}" if plugins else "")
        raise AgentSpecError(
            f"agent spec {spec!r} is not one of {allowed} and not of the form MODULE:FACTORY or FILE.py:FACTORY"
        )
    is_file = source.endswith(".py")
    module = _import_file(source, spec) if is_file else _import_module(source, spec)
    where = f"file {source!r}" if is_file else f"module {source!r}"
    try:
        obj = getattr(module, attr)
    except AttributeError:
        names = sorted(n for n in vars(module) if not n.startswith("_"))
        public = [n for n in names if callable(getattr(module, n)) or isinstance(getattr(module, n), Agent)]
        hint = did_you_mean(attr, public, n=1)
        raise AgentSpecError(
            f"agent spec {spec!r}: {where} has no {attr!r}{hint} (its callables: {', '.join(public) or 'none'})"
        ) from None
    return build_agent(obj, spec, kwargs)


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


#: The Stable-Baselines3 algorithms ``sb3:ALGO:MODEL.zip`` loads.
SB3_ALGOS = ("PPO", "SAC", "TD3", "A2C", "DQN")
#: What loading an SB3 zip replaces instead of unpickling: the training schedules (functions, which may
#: not unpickle under another Python or SB3 version), not needed to act.
SB3_CUSTOM_OBJECTS = {
    "learning_rate": 0.0,
    "lr_schedule": lambda _: 0.0,
    "clip_range": lambda _: 0.0,
    "exploration_schedule": lambda _: 0.0,
}


def load_sb3(spec: str) -> SB3Agent:
    """The model of ``sb3:ALGO:MODEL.zip``, loaded with SB3's own ``ALGO.load`` on the CPU.

    The zip holds pickled parts (the spaces, the policy's settings): loading it runs what they hold,
    as SB3's own loading does; load only models you trust (``docs/robustness.md``).
    """
    _, _, rest = spec.partition(":")
    algo, sep, path = rest.partition(":")
    if not sep or not path:
        raise AgentSpecError(f"agent spec {spec!r}: give sb3:ALGO:MODEL.zip, ALGO one of {', '.join(SB3_ALGOS)}")
    if algo.upper() not in SB3_ALGOS:
        hint = did_you_mean(algo.upper(), SB3_ALGOS, n=1)
        raise AgentSpecError(
            f"agent spec {spec!r}: unknown SB3 algorithm {algo!r}{hint} (allowed: {', '.join(SB3_ALGOS)})"
        )
    file = Path(path).expanduser()
    if not file.is_file() and file.suffix != ".zip" and file.with_suffix(".zip").is_file():
        file = file.with_suffix(".zip")  # SB3's save() adds .zip: accept the name it was saved under
    if not file.is_file():
        raise AgentSpecError(f"agent spec {spec!r}: the model file {path!r} does not exist")
    try:
        import stable_baselines3
    except ImportError as err:
        raise AgentSpecError(
            f"agent spec {spec!r}: stable-baselines3 is not installed (pip install stable-baselines3)"
        ) from err
    cls = getattr(stable_baselines3, algo.upper())
    try:
        model = cls.load(file, device="cpu", custom_objects=SB3_CUSTOM_OBJECTS)
    except Exception as err:
        raise AgentSpecError(
            f"agent spec {spec!r}: {algo.upper()}.load({str(file)!r}) failed ({type(err).__name__}: {err}); "
            f"is it a {algo.upper()} model saved by Stable-Baselines3?"
        ) from err
    return SB3Agent(model, source=file)


def as_agent(
    obj: Any, seed: int | None = 0, env_kwargs: dict[str, Any] | None = None, agent_args: dict[str, Any] | None = None
) -> Any:
    """An object following the agent protocol, from an agent, a class, a callable, an SB3 model or a spec.

    ``env_kwargs`` are the evaluated envs' settings: the planner is built for their process.
    ``agent_args`` go to a class or factory (``compenv eval --agent-arg KEY=VALUE``).
    """
    agent_args = dict(agent_args or {})
    if isinstance(obj, str):
        from compenv.reference import ExpertAgent, RandomAgent

        builtin = obj in ("random", "expert", "planner") or obj.startswith(("planner:", "constant:", "sb3:"))
        if agent_args and (builtin or obj.partition(":")[0] in agent_plugins()):
            raise AgentSpecError(
                f"agent spec {obj!r} takes no --agent-arg (got {', '.join(sorted(agent_args))}): they go to a "
                "class or factory given as MODULE:NAME or FILE.py:NAME"
            )
        if obj == "random":
            return RandomAgent(seed=seed)
        if obj == "expert":
            return ExpertAgent()
        if obj == "planner" or obj.startswith("planner:"):
            return _planner(obj, env_kwargs)
        if obj.startswith("constant:"):
            return _constant(obj)
        if obj.startswith("sb3:"):
            return load_sb3(obj)
        if obj.partition(":")[0] in agent_plugins():
            return as_agent(load_plugin(obj), seed=seed)
        return as_agent(load_factory(obj, **agent_args), seed=seed)
    if inspect.isclass(obj):
        return as_agent(build_agent(obj, f"{obj.__module__}:{obj.__qualname__}", agent_args), seed=seed)
    if agent_args:
        raise AgentSpecError(
            f"agent_args ({', '.join(sorted(agent_args))}) go to a class or a spec naming a factory, "
            f"not to a {type(obj).__name__}"
        )
    if _is_sb3_model(obj):
        return SB3Agent(obj)
    if isinstance(obj, Agent):
        return obj
    if callable(obj):
        return CallableAgent(obj)
    raise AgentSpecError(
        f"cannot use {type(obj).__name__} as an agent: give an object with act(obs, info), a class, a callable, "
        f"a Stable-Baselines3 model, {', '.join(repr(b) for b in BUILTIN_AGENTS)}, 'sb3:ALGO:MODEL.zip', "
        "'MODULE:FACTORY' or 'FILE.py:FACTORY'"
    )
