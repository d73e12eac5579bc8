"""Configs: YAML presets loaded into dataclasses, with ``key=value`` overrides; unknown keys are errors.

A presets file maps preset names to mappings of config keys. A preset may start from another one
with ``base: <name>`` (applied first, then its own keys). Nested dataclasses are addressed with
dotted keys on the command line (``--set model.deter=64``) and with nested mappings in YAML.

    cfg = load_config(WorldModelConfig, PRESETS_FILE, "tiny", ["factorized=false", "lr=3e-4"])

Values are checked against the field's type (``int``, ``float``, ``bool``, ``str``, tuples and
lists of those, ``X | None``, nested dataclasses) and a mismatch names the key, the value and the
expected type.
"""

from __future__ import annotations

import dataclasses
import os
import types
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

import yaml

T = TypeVar("T")

__all__ = [
    "MISSING",
    "ConfigError",
    "config_diff",
    "config_from_dict",
    "config_to_dict",
    "load_config",
    "load_presets",
    "parse_overrides",
    "require_at_least",
]


class ConfigError(ValueError):
    """A bad preset name, key or value."""


@dataclasses.dataclass(frozen=True)
class _Override:
    """A command-line value: its text (what a ``str`` field gets) and its YAML reading (the others)."""

    text: str
    value: Any


def load_presets(path: str | os.PathLike) -> dict[str, dict[str, Any]]:
    """The presets of a YAML file, each resolved through its ``base`` chain."""
    path = Path(path)
    try:
        raw = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"presets file {str(path)!r} does not exist") from None
    except yaml.YAMLError as err:
        raise ConfigError(f"presets file {str(path)!r} is not valid YAML: {err}") from None
    if not isinstance(raw, Mapping) or not all(isinstance(v, Mapping) for v in raw.values()):
        raise ConfigError(f"presets file {str(path)!r} must map preset names to mappings of keys")

    def resolve(name: str, seen: tuple[str, ...]) -> dict[str, Any]:
        if name in seen:
            raise ConfigError(f"presets file {str(path)!r}: 'base' cycle {' -> '.join((*seen, name))}")
        if name not in raw:
            raise ConfigError(f"presets file {str(path)!r}: unknown base preset {name!r}; known: {', '.join(raw)}")
        own = dict(raw[name])
        base = own.pop("base", None)
        return _merge(resolve(base, (*seen, name)), own) if base else own

    return {name: resolve(name, ()) for name in raw}


def _merge(base: Mapping[str, Any], update: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in update.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def parse_overrides(overrides: Sequence[str] | Mapping[str, Any] | None) -> dict[str, Any]:
    """``["a=1", "model.deter=64"]`` (values parsed as YAML) or a mapping, as a nested mapping."""
    if overrides is None:
        return {}
    if isinstance(overrides, Mapping):
        items = list(overrides.items())
    else:
        items = []
        for item in overrides:
            if not isinstance(item, str) or "=" not in item:
                raise ConfigError(f"an override must look like key=value, got {item!r}")
            key, text = item.split("=", 1)
            try:
                value = yaml.safe_load(text) if text.strip() else ""
            except yaml.YAMLError:
                value = text
            items.append((key.strip(), _Override(text, value)))
    nested: dict[str, Any] = {}
    for key, value in items:
        parts = str(key).split(".")
        if not all(parts):
            raise ConfigError(f"bad override key {key!r}")
        node = nested
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"override {key!r} conflicts with another override of {part!r}")
        node[parts[-1]] = value
    return nested


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def _coerce(value: Any, tp: Any, key: str) -> Any:
    """``value`` checked (and lightly converted: int -> float, list -> tuple) against type ``tp``."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if isinstance(value, _Override):
        if tp is str:
            return value.text
        if value.value is None and (tp is Any or type(None) in args):
            return None
        if origin not in (typing.Union, types.UnionType):
            value = value.value
    if tp is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(value, arg, key)
            except ConfigError as err:
                errors.append(str(err))
        shown = value.text if isinstance(value, _Override) else value
        raise ConfigError(f"{key}: {shown!r} is not a {' or '.join(map(_type_name, args))} ({'; '.join(errors)})")
    if origin is typing.Literal:
        if value not in args:
            raise ConfigError(f"{key}: {value!r} is not allowed; allowed: {', '.join(map(repr, args))}")
        return value
    if dataclasses.is_dataclass(tp):
        if isinstance(value, tp):
            return value
        if not isinstance(value, Mapping):
            raise ConfigError(f"{key}: expected a mapping of {tp.__name__} keys, got {value!r}")
        return config_from_dict(tp, value, prefix=f"{key}.")
    if origin in (tuple, list) or tp in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key}: expected a list, got {value!r}")
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(args) != len(value):
                raise ConfigError(f"{key}: expected {len(args)} items, got {len(value)} ({value!r})")
            items = [_coerce(v, a, f"{key}[{i}]") for i, (v, a) in enumerate(zip(value, args, strict=True))]
        else:
            item_type = args[0] if args else Any
            items = [_coerce(v, item_type, f"{key}[{i}]") for i, v in enumerate(value)]
        return tuple(items) if (origin or tp) is tuple else list(items)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key}: expected true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, str):  # "1_000" and the like, which YAML 1.1 leaves as strings
            try:
                value = int(value)
            except ValueError:
                pass
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key}: expected an int, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, str):  # "3e-4": YAML 1.1 reads it as a string
            try:
                value = float(value)
            except ValueError:
                pass
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key}: expected a number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key}: expected a string, got {value!r}")
        return value
    if isinstance(tp, type) and not isinstance(value, tp):
        raise ConfigError(f"{key}: expected a {tp.__name__}, got {value!r}")
    return value


def config_from_dict(cls: type[T], data: Mapping[str, Any], prefix: str = "") -> T:
    """A ``cls`` dataclass from ``data`` (missing keys keep their defaults; unknown keys are errors)."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"expected a mapping of {cls.__name__} keys, got {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        names = ", ".join(f"{prefix}{k}" for k in unknown)
        raise ConfigError(f"unknown config keys: {names}; allowed: {', '.join(prefix + k for k in fields)}")
    hints = typing.get_type_hints(cls)
    values = {}
    for name, value in data.items():
        field_type = hints[name]
        if dataclasses.is_dataclass(field_type) and isinstance(value, Mapping):
            # a partial mapping updates the field's default rather than replacing it
            f = fields[name]
            default = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
            base = config_to_dict(default) if dataclasses.is_dataclass(default) else {}
            value = _merge(base, value)
        values[name] = _coerce(value, field_type, prefix + name)
    try:
        return cls(**values)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{cls.__name__}: {err}") from None


def config_to_dict(cfg: Any) -> dict[str, Any]:
    """The dataclass as plain YAML/JSON values (tuples become lists)."""

    def plain(value: Any) -> Any:
        if dataclasses.is_dataclass(value):
            return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
        if isinstance(value, (list, tuple)):
            return [plain(v) for v in value]
        if isinstance(value, Mapping):
            return {k: plain(v) for k, v in value.items()}
        return value

    return plain(cfg)


def load_config(
    cls: type[T],
    presets_file: str | os.PathLike,
    preset: str,
    overrides: Sequence[str] | Mapping[str, Any] | None = None,
) -> T:
    """Preset ``preset`` of ``presets_file`` with ``overrides`` applied, as a ``cls`` dataclass."""
    presets = load_presets(presets_file)
    if preset not in presets:
        raise ConfigError(f"unknown preset {preset!r}; known: {', '.join(presets)}")
    return config_from_dict(cls, _merge(presets[preset], parse_overrides(overrides)))


def require_at_least(cfg: Any, minimum: int, names: Sequence[str], prefix: str = "") -> None:
    """For a config's ``__post_init__``: a :class:`ConfigError` naming the first of ``names`` below ``minimum``."""
    for name in names:
        value = getattr(cfg, name)
        if value < minimum:
            raise ConfigError(f"{prefix}{name} must be >= {minimum}, got {value!r}")


class _Missing:
    """The value of a key a config dict does not have (shown as ``<missing>`` in messages)."""

    def __repr__(self) -> str:
        return "<missing>"


#: What :func:`config_diff` and the resume messages read for a key that a config lacks.
MISSING: Any = _Missing()


def config_diff(expected: Mapping[str, Any], found: Mapping[str, Any], prefix: str = "") -> list[str]:
    """Dotted keys whose values differ between two config dicts (missing on one side included)."""
    keys = []
    for key in sorted(set(expected) | set(found)):
        a, b = expected.get(key, MISSING), found.get(key, MISSING)
        if isinstance(a, Mapping) and isinstance(b, Mapping):
            keys.extend(config_diff(a, b, f"{prefix}{key}."))
        elif a != b:
            keys.append(f"{prefix}{key}")
    return keys
