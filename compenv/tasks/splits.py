"""Compositional train/test splits: loading, validation, digests and generation.

A split file (YAML under ``task_splits/``) names a family, its train tasks and its test tasks; each
test task is a ``recombination`` (every token seen in training, the combination unseen) or
``novel`` (one named token never seen in training). Loading validates every rule, and the
``digest`` identifies the split's content, so results of different splits are never mixed.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np
import yaml

from compenv._checks import did_you_mean
from compenv.tasks.catalog import (
    FAMILY_FILES,
    PHASES,
    TaskSpec,
    data_file,
    get_family,
    get_task,
    set_split_loader,
    unknown_message,
)

KINDS = ("recombination", "novel")
_TOP_KEYS = {"name", "family", "description", "source", "train", "test"}


class SplitError(ValueError):
    """A split that breaks a rule; the message names the file, each bad task and the rule."""


@dataclass(frozen=True)
class Split:
    """A validated train/test split of one family's tasks."""

    name: str
    family: str
    train: tuple[str, ...]
    test: tuple[str, ...]
    novel_tokens: Mapping[str, Mapping[str, str]]
    description: str = ""
    source: str = ""
    kinds: Mapping[str, str] = field(default_factory=dict)
    digest: str = ""

    def phase(self, task: str | TaskSpec) -> str | None:
        """``"train"``, ``"test"`` or ``None`` when the task is not in this split."""
        name = get_task(task).name
        if name in self.train:
            return "train"
        if name in self.test:
            return "test"
        return None

    def kind(self, task: str | TaskSpec) -> str | None:
        """``"train"``, ``"recombination"``, ``"novel"``, or ``None`` when not in this split."""
        return self.kinds.get(get_task(task).name)

    def tasks(self, phase: str | None = None) -> list[TaskSpec]:
        """The task specs of one phase (``"train"``/``"test"``), or of both, in file order."""
        if phase is not None and phase not in PHASES:
            raise ValueError(f"unknown phase {phase!r}; allowed: {', '.join(PHASES)}")
        names = (self.train if phase != "test" else ()) + (self.test if phase != "train" else ())
        return [get_task(n) for n in names]

    def to_dict(self) -> dict[str, Any]:
        """The split as the YAML mapping it is written as."""
        test = []
        for t in self.test:
            entry: dict[str, Any] = {"task": t, "kind": self.kinds[t]}
            if t in self.novel_tokens:
                entry["novel"] = dict(self.novel_tokens[t])
            test.append(entry)
        out: dict[str, Any] = {"name": self.name, "family": self.family}
        if self.description:
            out["description"] = self.description
        out.update(train=list(self.train), test=test)
        return out

    def to_yaml(self, path: str | os.PathLike | None = None) -> str:
        """The split as YAML text; written atomically to ``path`` when given."""
        text = yaml.safe_dump(self.to_dict(), sort_keys=False, width=100)
        if path is not None:
            from compenv.io import atomic_write_text

            atomic_write_text(path, text)
        return text


def _digest(family: str, train: Sequence[str], test_entries: Sequence[tuple[str, str, dict]]) -> str:
    """Hash of the split's normalized content: tasks with their tokens, kinds and novel tokens.

    Order, name and description do not count; a change of any task's tokens in the catalog does.
    """
    fam = get_family(family)
    content = {
        "family": family,
        "train": sorted([t, dict(fam.tasks[t].tokens)] for t in train),
        "test": sorted(
            [t, kind, dict(sorted(novel.items())), dict(fam.tasks[t].tokens)] for t, kind, novel in test_entries
        ),
    }
    blob = json.dumps(content, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def parse_split(data: Any, source: str = "<split>") -> Split:
    """Validate a split's content (as read from YAML) and build the :class:`Split`.

    Raises :class:`SplitError` listing every broken rule, each with the file and the task.
    """
    where = source

    def fail(problems: list[str]) -> SplitError:
        lines = "\n".join(f"  - {p}" for p in problems)
        return SplitError(f"{where}: invalid split:\n{lines}")

    if not isinstance(data, dict):
        raise fail(["a split is a mapping with keys name, family, train, test"])
    problems = [f"missing key {k!r}" for k in ("name", "family", "train", "test") if k not in data]
    unknown_keys = set(data) - _TOP_KEYS
    if unknown_keys:
        problems.append(f"unknown keys {sorted(unknown_keys)}; allowed: {sorted(_TOP_KEYS)}")
    if problems:
        raise fail(problems)
    family_name = str(data["family"])
    if family_name not in FAMILY_FILES:
        raise fail([unknown_message("family", family_name, FAMILY_FILES)])
    fam = get_family(family_name)
    train_raw, test_raw = data["train"], data["test"]
    if not isinstance(train_raw, list) or not train_raw:
        raise fail(["'train' must be a non-empty list of task names"])
    if not isinstance(test_raw, list) or not test_raw:
        raise fail(["'test' must be a non-empty list of {task, kind[, novel]} entries"])

    def known(task: str, section: str) -> bool:
        if task in fam.tasks:
            return True
        hint = did_you_mean(task, fam.tasks)
        problems.append(f"task {task!r} in {section}: unknown task of family {family_name!r}{hint}")
        return False

    train = [str(t) for t in train_raw]
    for task, count in Counter(train).items():
        if count > 1:
            problems.append(f"task {task!r}: listed {count} times in train (duplicate)")
    train_ok = [t for t in dict.fromkeys(train) if known(t, "train")]

    test_entries: list[tuple[str, str, dict[str, str]]] = []
    for i, entry in enumerate(test_raw):
        if isinstance(entry, str):
            entry = {"task": entry}
        if not isinstance(entry, dict) or "task" not in entry:
            problems.append(f"test entry #{i + 1}: must be a mapping with 'task' and 'kind'")
            continue
        task = str(entry["task"])
        extra = set(entry) - {"task", "kind", "novel"}
        if extra:
            problems.append(f"task {task!r} in test: unknown keys {sorted(extra)}; allowed: task, kind, novel")
        kind = entry.get("kind")
        if kind not in KINDS:
            problems.append(f"task {task!r} in test: kind {kind!r} is not one of {', '.join(KINDS)}")
            continue
        novel = entry.get("novel") or {}
        if not isinstance(novel, dict):
            problems.append(f"task {task!r} in test: 'novel' must map a component to the novel token")
            continue
        test_entries.append((task, kind, {str(k): str(v) for k, v in novel.items()}))
    for task, count in Counter(t for t, _, _ in test_entries).items():
        if count > 1:
            problems.append(f"task {task!r}: listed {count} times in test (duplicate)")
    first: dict[str, tuple[str, str, dict[str, str]]] = {}
    for entry in test_entries:
        first.setdefault(entry[0], entry)
    test_entries = [e for e in first.values() if known(e[0], "test")]
    for task in sorted(set(train_ok) & {t for t, _, _ in test_entries}):
        problems.append(f"task {task!r}: in both train and test")

    seen: dict[str, set[str]] = {c: set() for c in fam.components}
    for t in train_ok:
        for c, tok in fam.tasks[t].tokens.items():
            seen[c].add(tok)
    train_combos = {tuple(fam.tasks[t].tokens.values()): t for t in train_ok}
    for task, kind, novel in test_entries:
        tokens = fam.tasks[task].tokens
        unseen = {c: tok for c, tok in tokens.items() if tok not in seen[c]}
        if kind == "recombination":
            if novel:
                problems.append(f"task {task!r}: a recombination has no novel token, but 'novel' is {novel}")
            for c, tok in unseen.items():
                problems.append(
                    f"task {task!r}: recombination whose {c} token {tok!r} never appears in train "
                    f"(mark it novel with novel: {{{c}: {tok}}}, or train on a task with that token)"
                )
            combo = tuple(tokens.values())
            if not unseen and combo in train_combos:
                problems.append(
                    f"task {task!r}: recombination with the same tokens {dict(tokens)} as train task "
                    f"{train_combos[combo]!r}: that combination is not unseen"
                )
        else:
            if not novel:
                problems.append(f"task {task!r}: a novel task must name its novel token, e.g. novel: {{verb: ...}}")
            elif len([c for c in novel if c in tokens]) > 1:
                problems.append(
                    f"task {task!r}: a novel task holds one novel token, this one names {len(novel)} ({novel}): "
                    "test one unseen token at a time"
                )
            for c, tok in novel.items():
                if c not in tokens:
                    problems.append(f"task {task!r}: novel component {c!r} is not one of {', '.join(tokens)}")
                elif tokens[c] != tok:
                    problems.append(f"task {task!r}: novel {c} {tok!r} is not the task's {c} token {tokens[c]!r}")
                elif tok in seen[c]:
                    users = [t for t in train_ok if fam.tasks[t].tokens[c] == tok]
                    problems.append(
                        f"task {task!r}: novel {c} token {tok!r} does appear in train (in {', '.join(users)})"
                    )
            for c, tok in unseen.items():
                if c not in novel:
                    problems.append(
                        f"task {task!r}: its {c} token {tok!r} never appears in train but is not named in 'novel'"
                    )
    if problems:
        raise fail(problems)
    kinds = {t: "train" for t in train_ok} | {t: k for t, k, _ in test_entries}
    return Split(
        name=str(data["name"]),
        family=family_name,
        train=tuple(train_ok),
        test=tuple(t for t, _, _ in test_entries),
        novel_tokens=MappingProxyType({t: MappingProxyType(n) for t, _, n in test_entries if n}),
        description=str(data.get("description", "")).strip(),
        source=source,
        kinds=MappingProxyType(kinds),
        digest=_digest(family_name, train_ok, test_entries),
    )


def available_splits() -> list[str]:
    """Names of the splits shipped in ``task_splits/``."""
    catalogs = set(FAMILY_FILES.values())
    folder = data_file("")
    return sorted(p.stem for p in folder.glob("*.yaml") if p.name not in catalogs)


@cache
def _load_builtin(name: str) -> Split:
    path = data_file(f"{name}.yaml")
    return _load_file(path)


def _load_file(path: Path) -> Split:
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise SplitError(f"{path}: not valid YAML: {err}") from None
    return parse_split(data, str(path))


def load_split(name_or_path: str | os.PathLike | Split) -> Split:
    """A split by the name of a shipped one (``"wm3c"``) or by the path of a YAML file."""
    if isinstance(name_or_path, Split):
        return name_or_path
    text = os.fspath(name_or_path)
    path = Path(text)
    if path.suffix in (".yaml", ".yml") or os.sep in text or path.is_file():
        if not path.is_file():
            raise FileNotFoundError(f"split file {text!r} does not exist")
        return _load_file(path)
    if text not in available_splits():
        raise ValueError(unknown_message("split", text, available_splits()) + " Or give the path of a YAML file.")
    return _load_builtin(text)


def leave_combinations_out(
    n_combinations: int = 1,
    seed: int = 0,
    family: str = "metaworld",
    pool: Sequence[str] | None = None,
    min_support: int = 2,
    name: str | None = None,
) -> Split:
    """A random split holding out ``n_combinations`` token combinations as recombination tests.

    Every task of ``pool`` (default: the whole family) with a held-out combination goes to test;
    the rest train. A combination is eligible only if, without it, each of its tokens still
    appears in at least ``min_support`` train tasks. The same seed gives the same split.
    """
    fam = get_family(family)
    names = list(pool) if pool is not None else list(fam.tasks)
    for n in names:
        if n not in fam.tasks:
            raise ValueError(unknown_message(f"task of family {family!r}", n, fam.tasks))
    if n_combinations < 1:
        raise ValueError(f"n_combinations must be >= 1, got {n_combinations}")
    by_combo: dict[tuple[str, ...], list[str]] = {}
    for n in names:
        by_combo.setdefault(tuple(fam.tasks[n].tokens.values()), []).append(n)
    comps = list(fam.components)
    rng = np.random.default_rng(seed)
    order = [tuple(c) for c in rng.permutation(np.array(list(by_combo), dtype=object))]
    held: list[tuple[str, ...]] = []
    for combo in order:
        if len(held) == n_combinations:
            break
        train = [n for c, ns in by_combo.items() if c not in held and c != combo for n in ns]
        support = [Counter(fam.tasks[t].tokens[c] for t in train) for c in comps]
        # holding this combination out must not starve the tokens of the ones already held out
        if all(support[i][tok] >= min_support for h in held + [combo] for i, tok in enumerate(h)):
            held.append(combo)
    if len(held) < n_combinations:
        raise ValueError(
            f"only {len(held)} combinations of {len(by_combo)} can be held out with min_support={min_support}; "
            f"ask for fewer, lower min_support or widen the pool"
        )
    test = [n for c in held for n in by_combo[c]]
    data = {
        "name": name or f"{family}-loco{n_combinations}-seed{seed}",
        "family": family,
        "description": (
            f"leave_combinations_out(n_combinations={n_combinations}, seed={seed}, min_support={min_support})"
        ),
        "train": [n for n in names if n not in test],
        "test": [{"task": t, "kind": "recombination"} for t in test],
    }
    return parse_split(data, source=f"<generated {data['name']}>")


# TaskSpec.phase/kind load splits by name through this module's loader
set_split_loader(load_split)
