"""What affects results, apart from the agent's actions: the environment settings and the report's stamp.

:func:`resolved_env_kwargs` fills in every environment setting from the env class's defaults, so
that two reports state the same settings the same way; :func:`make_stamp` adds the split, the
package versions, the renderer, the agent and the date.
"""

from __future__ import annotations

import datetime as dt
import importlib
import inspect
from importlib import metadata
from typing import Any

from compenv.eval.agent_api import describe, is_privileged
from compenv.registration import ENTRY_POINTS
from compenv.tasks.splits import Split


def env_class(family: str) -> type:
    """The environment class a family's ids are registered with."""
    module, _, name = ENTRY_POINTS[family].partition(":")
    return getattr(importlib.import_module(module), name)


_NOT_SETTINGS = ("self", "task", "render_mode", "render_size", "privileged")
#: What each family's info holds that a learning agent must not read: only privileged agents get it
#: (the envs leave it out unless made with ``privileged=True``; the loop drops it too).
PRIVILEGED_INFO = {"metaworld": ("state", "variation"), "synthetic": ("latent",)}


#: Settings added after reports were first written, with their defaults: stamped only when set otherwise,
#: so that a report written before them and one written since with the default state the same settings
#: (and merge).
LATER_SETTINGS = {"include_text": False}


def family_env_kwargs(family: str, env_kwargs: dict[str, Any], privileged: bool) -> dict[str, Any]:
    """``env_kwargs`` for the envs of ``family``, with the true state in their info only if ``privileged``."""
    out = {k: v for k, v in env_kwargs.items() if k != "privileged"}
    out["privileged"] = bool(privileged)
    return out


def scored_by(family: str) -> str:
    """How the protocol scores a family's episodes: ``"success"``, or ``"return"`` where its envs report no success.

    CompSynth tasks have no goal: their episodes are scored by return, and their success is
    recorded as not applicable (``None``), never as a failure.
    """
    return "success" if getattr(env_class(family), "reports_success", True) else "return"


def resolved_env_kwargs(env_kwargs: dict[str, Any], family: str = "metaworld") -> dict[str, Any]:
    """Every environment setting that affects results: the given ones over the env's defaults."""
    params = inspect.signature(env_class(family).__init__).parameters
    named = (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)
    settings = {k: p for k, p in params.items() if k not in _NOT_SETTINGS and p.kind in named}
    unknown = sorted(set(env_kwargs) - set(settings) - {"render_mode", "render_size", "privileged"})
    if unknown:
        raise ValueError(f"unknown environment settings {unknown}; allowed: {', '.join(sorted(settings))}")
    out = {k: p.default for k, p in settings.items() if p.default is not inspect.Parameter.empty}
    out.update({k: v for k, v in env_kwargs.items() if k != "privileged"})  # stamped on its own
    out = {k: v for k, v in out.items() if not (k in LATER_SETTINGS and v == LATER_SETTINGS[k])}
    return {k: list(v) if isinstance(v, tuple) else v for k, v in out.items()}


def _versions() -> dict[str, str]:
    out = {}
    for pkg in ("compenv", "metaworld", "mujoco", "gymnasium", "numpy"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def make_stamp(
    split: Split, env_kwargs: dict[str, Any], agent: Any, privileged: bool | None = None, **extra: Any
) -> dict[str, Any]:
    """What affects results: split, environment settings, versions, renderer, agent, date."""
    backend = None
    if split.family == "metaworld" and env_kwargs.get("obs_mode", "pixels") != "state":
        from compenv.envs.rendering import gl_backend

        backend = gl_backend()
    stamp = {
        "split": split.name,
        "split_digest": split.digest,
        "env_kwargs": env_kwargs,
        "versions": _versions(),
        "render": {"backend": backend, "quality": env_kwargs.get("render_quality")},
        "agent": describe(agent),
        "privileged": is_privileged(agent) if privileged is None else bool(privileged),
        "scored_by": scored_by(split.family),
        "date": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
    }
    stamp.update(extra)
    return stamp
