"""Who was evaluated: an agent's name and the fingerprint of what was evaluated, stamped in every report.

Two reports merge only when they are of one agent: the same name and the same fingerprint
(:func:`compenv.eval.compat.check_compatible`). The fingerprint is ``"sha256:HEX"`` of

- the model or checkpoint file an agent was loaded from (``sb3:ALGO:MODEL.zip``; an agent whose
  ``source`` names a file);
- an agent's own ``fingerprint`` (an attribute or a method), when it has one;
- a Stable-Baselines3 model given as an object: its parameters;
- else what built it: a class's or factory's qualified name and its arguments (``--agent-arg``), a
  plugin's name and argument, a built-in agent's spec, a function's or an instance's qualified name.
"""

from __future__ import annotations

import hashlib
import inspect
import json
from pathlib import Path
from typing import Any

__all__ = ["agent_fingerprint", "file_digest"]


def file_digest(path: str | Path) -> str:
    """``"sha256:HEX"`` of a file's bytes, read in chunks."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            digest.update(chunk)
    return f"sha256:{digest.hexdigest()}"


def _digest(what: dict[str, Any]) -> str:
    blob = json.dumps(what, sort_keys=True, default=repr, separators=(",", ":")).encode()
    return f"sha256:{hashlib.sha256(blob).hexdigest()}"


def _qualname(obj: Any) -> str:
    return f"{getattr(obj, '__module__', '?')}.{getattr(obj, '__qualname__', type(obj).__qualname__)}"


def _sb3_parameters_digest(model: Any) -> str:
    digest = hashlib.sha256(type(model).__name__.encode())
    for key, value in sorted(model.policy.state_dict().items()):
        digest.update(key.encode())
        digest.update(value.detach().cpu().numpy().tobytes())
    return f"sha256:{digest.hexdigest()}"


def agent_fingerprint(given: Any, agent: Any, agent_args: dict[str, Any] | None = None) -> str:
    """The fingerprint of what was evaluated: ``given`` is what the caller passed (a spec, a class, an
    object), ``agent`` what it became (:func:`compenv.eval.adapters.as_agent`)."""
    own = getattr(agent, "fingerprint", None)
    if callable(own):
        own = own()
    if own:
        return str(own)
    source = getattr(agent, "source", None)
    if isinstance(source, (str, Path)) and Path(source).is_file():
        return file_digest(source)
    args = dict(agent_args or {})
    if isinstance(given, str):
        from compenv.eval.adapters import BUILTIN_AGENTS, agent_plugins, split_spec

        head = given.partition(":")[0]
        if given in BUILTIN_AGENTS or head == "planner":
            return _digest({"builtin": given})
        if head in agent_plugins():
            return _digest({"plugin": head, "arg": given.partition(":")[2]})
        source_name, attr = split_spec(given)
        module = Path(source_name).stem if source_name.endswith(".py") else source_name
        return _digest({"factory": f"{module}.{attr}", "args": args})
    if inspect.isclass(given):
        return _digest({"factory": _qualname(given), "args": args})
    model = getattr(agent, "model", None)
    if model is not None and hasattr(model, "policy") and hasattr(model.policy, "state_dict"):
        return _sb3_parameters_digest(model)
    if inspect.isfunction(given) or inspect.ismethod(given):
        return _digest({"function": _qualname(given)})
    return _digest({"instance": _qualname(type(given))})
