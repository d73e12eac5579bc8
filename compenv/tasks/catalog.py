"""The task catalog: every task of every family, with its language tokens.

A *family* is one kind of environment (Meta-World for CompMW) with its own language components
(``verb`` and ``object`` for CompMW), each an ordered vocabulary so that a token's integer id is
stable. The data lives in YAML files under ``task_splits/``; this module only loads and checks it.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from functools import cache
from importlib import resources
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np
import yaml

from compenv._checks import did_you_mean

#: Catalog file of each family, inside the ``task_splits`` package.
FAMILY_FILES: dict[str, str] = {"metaworld": "tasks.yaml", "synthetic": "synthetic_tasks.yaml"}

PHASES = ("train", "test")


#: Loads a split by name for :meth:`TaskSpec.phase` and :meth:`TaskSpec.kind`. Splits are validated
#: against this catalog, so the catalog cannot import them: :mod:`compenv.tasks.splits` hands its
#: ``load_split`` over with :func:`set_split_loader` when it is imported (``import compenv`` does).
_split_loader: Callable[[str], Any] | None = None


def set_split_loader(loader: Callable[[str], Any]) -> None:
    """Give the catalog the function that loads a split by name (see ``_split_loader``)."""
    global _split_loader
    _split_loader = loader


def _load_split(name: str) -> Any:
    if _split_loader is None:
        raise RuntimeError("no split loader: import compenv.tasks.splits first (import compenv does)")
    return _split_loader(name)


class UnknownTaskError(KeyError, ValueError):
    """A task name or environment id that no family of the catalog holds."""

    def __str__(self) -> str:  # KeyError would quote the whole message
        return str(self.args[0])


class CatalogError(ValueError):
    """A catalog file that breaks one of the catalog's rules."""


def unknown_message(what: str, name: str, known: Iterable[str]) -> str:
    """A message for an unknown ``name`` that suggests the closest known ones."""
    known = sorted(known)
    return f"unknown {what} {name!r}.{did_you_mean(name, known, sentence=True)} Known: {', '.join(known)}."


@dataclass(frozen=True, eq=False)
class TaskSpec:
    """One task: its name, environment id, tokens and description.

    ``tokens`` maps each language component of the family to this task's token, and
    ``token_ids`` gives their integer ids in component order (the ``tokens`` observation entry).
    Two specs are equal when they name the same task of the same family.
    """

    name: str
    family: str
    env_id: str
    tokens: Mapping[str, str]
    token_ids: tuple[int, ...]
    description: str
    metaworld_name: str | None = None
    extra: Mapping[str, Any] = field(default_factory=dict, repr=False)

    @property
    def verb(self) -> str:
        """The ``verb`` token (CompMW tasks)."""
        return self._token("verb")

    @property
    def object(self) -> str:
        """The ``object`` token (CompMW tasks)."""
        return self._token("object")

    def _token(self, component: str) -> str:
        if component not in self.tokens:
            raise AttributeError(
                f"task {self.name!r} of family {self.family!r} has no {component!r} component; "
                f"its components are {', '.join(self.tokens)}"
            )
        return self.tokens[component]

    def phase(self, split: str = "wm3c") -> str | None:
        """``"train"``, ``"test"`` or ``None`` (not in the split) for this task in ``split``."""
        return _load_split(split).phase(self.name)

    def kind(self, split: str = "wm3c") -> str | None:
        """``"train"``, ``"recombination"``, ``"novel"`` or ``None`` for this task in ``split``."""
        return _load_split(split).kind(self.name)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, TaskSpec):
            return NotImplemented
        return (self.family, self.name) == (other.family, other.name)

    def __hash__(self) -> int:
        return hash((self.family, self.name))


@dataclass(frozen=True)
class Family:
    """A family of tasks sharing one set of language components."""

    name: str
    env_namespace: str
    components: Mapping[str, tuple[str, ...]]
    tasks: Mapping[str, TaskSpec]
    source: str

    def token_id(self, component: str, token: str) -> int:
        """The stable integer id of ``token`` in ``component``'s vocabulary."""
        if component not in self.components:
            raise ValueError(unknown_message(f"component of family {self.name!r}", component, self.components))
        vocab = self.components[component]
        if token not in vocab:
            raise ValueError(unknown_message(f"{component} token", token, vocab))
        return vocab.index(token)

    @property
    def nvec(self) -> np.ndarray:
        """Vocabulary size per component: the ``nvec`` of the ``tokens`` MultiDiscrete space."""
        return np.array([len(v) for v in self.components.values()], dtype=np.int64)


def _read_yaml(path: Path | str, text: str | None = None) -> Any:
    try:
        return yaml.safe_load(text if text is not None else Path(path).read_text())
    except yaml.YAMLError as err:
        raise CatalogError(f"{path}: not valid YAML: {err}") from None


def _parse_family(data: Any, source: str) -> Family:
    """Build a :class:`Family` from a catalog file's content, checking every rule."""
    problems: list[str] = []
    if not isinstance(data, dict):
        raise CatalogError(f"{source}: a catalog is a mapping with keys family, env_namespace, components, tasks")
    for key in ("family", "env_namespace", "components", "tasks"):
        if key not in data:
            problems.append(f"missing key {key!r}")
    extra = set(data) - {"family", "env_namespace", "components", "tasks"}
    if extra:
        problems.append(f"unknown keys {sorted(extra)}")
    if problems:
        raise CatalogError(f"{source}: " + "; ".join(problems))
    name, namespace = str(data["family"]), str(data["env_namespace"])
    components: dict[str, tuple[str, ...]] = {}
    if not isinstance(data["components"], dict) or not data["components"]:
        raise CatalogError(f"{source}: 'components' must map each component to its list of tokens")
    for comp, vocab in data["components"].items():
        if not isinstance(vocab, list) or not vocab:
            problems.append(f"component {comp!r}: vocabulary must be a non-empty list")
            continue
        vocab = tuple(str(v) for v in vocab)
        dupes = sorted({v for v in vocab if vocab.count(v) > 1})
        if dupes:
            problems.append(f"component {comp!r}: duplicate tokens {dupes}")
        components[str(comp)] = vocab
    tasks: dict[str, TaskSpec] = {}
    used: dict[str, set[str]] = {c: set() for c in components}
    for task, entry in (data["tasks"] or {}).items():
        task = str(task)
        if not isinstance(entry, dict):
            problems.append(f"task {task!r}: entry must be a mapping")
            continue
        missing = [c for c in components if c not in entry]
        if missing:
            problems.append(f"task {task!r}: missing token for {missing}")
            continue
        if not str(entry.get("description", "")).strip():
            problems.append(f"task {task!r}: missing description")
        tokens = {c: str(entry[c]) for c in components}
        bad = [f"{c}={t!r}" for c, t in tokens.items() if t not in components[c]]
        if bad:
            problems.append(f"task {task!r}: tokens not in the vocabulary: {', '.join(bad)}")
            continue
        for c, t in tokens.items():
            used[c].add(t)
        known_keys = set(components) | {"description", "metaworld"}
        tasks[task] = TaskSpec(
            name=task,
            family=name,
            env_id=f"{namespace}/{task}-v0",
            tokens=MappingProxyType(tokens),
            token_ids=tuple(components[c].index(t) for c, t in tokens.items()),
            description=str(entry["description"]).strip(),
            metaworld_name=entry.get("metaworld"),
            extra=MappingProxyType({k: v for k, v in entry.items() if k not in known_keys}),
        )
    for comp, vocab in components.items():
        unused = [t for t in vocab if t not in used[comp]]
        if unused:
            problems.append(f"component {comp!r}: tokens used by no task: {unused}")
    if problems:
        raise CatalogError(f"{source}: " + "; ".join(problems))
    return Family(name, namespace, MappingProxyType(components), MappingProxyType(tasks), source)


def data_file(name: str) -> Path:
    """Path of a file shipped in the ``task_splits`` package."""
    return Path(str(resources.files("task_splits").joinpath(name)))


@cache
def get_family(name: str = "metaworld") -> Family:
    """The loaded, validated catalog of one family."""
    if name not in FAMILY_FILES:
        raise ValueError(unknown_message("family", name, FAMILY_FILES))
    path = data_file(FAMILY_FILES[name])
    return _parse_family(_read_yaml(path), str(path))


def families() -> tuple[Family, ...]:
    """Every family of the catalog."""
    return tuple(get_family(n) for n in FAMILY_FILES)


def _all_tasks() -> dict[str, TaskSpec]:
    out: dict[str, TaskSpec] = {}
    for fam in families():
        out.update(fam.tasks)
    return out


def get_task(name: str) -> TaskSpec:
    """The task named ``name`` (``"door-open"``) or with that env id (``"CompMW/door-open-v0"``)."""
    if isinstance(name, TaskSpec):
        return name
    everything = _all_tasks()
    if name in everything:
        return everything[name]
    by_id = {t.env_id: t for t in everything.values()}
    if name in by_id:
        return by_id[name]
    raise UnknownTaskError(unknown_message("task", str(name), everything))
