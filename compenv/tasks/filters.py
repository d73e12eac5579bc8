"""The task filter: the catalog's tasks matching tokens, a family, a split and its phase.

It reads the catalog and the splits, so it sits above both (``compenv.tasks(...)`` is this one).
"""

from __future__ import annotations

from compenv.tasks.catalog import PHASES, TaskSpec, families, get_family, get_task, unknown_message
from compenv.tasks.splits import load_split


def tasks(
    verb: str | None = None,
    object: str | None = None,  # noqa: A002 - the token's name
    split: str | None = None,
    phase: str | None = None,
    family: str | None = None,
) -> list[TaskSpec]:
    """The tasks matching every given filter, in catalog order (split order with ``split``).

    ``phase`` (``"train"`` or ``"test"``) needs ``split``.
    """
    if phase is not None:
        if phase not in PHASES:
            raise ValueError(f"unknown phase {phase!r}; allowed: {', '.join(PHASES)}")
        if split is None:
            raise ValueError(f"phase={phase!r} needs a split (e.g. split='wm3c')")
    if split is not None:
        sp = load_split(split)
        names = list(sp.train if phase in (None, "train") else ()) + list(sp.test if phase in (None, "test") else ())
        chosen = [get_task(n) for n in names]
    else:
        fams = [get_family(family)] if family is not None else families()
        chosen = [t for f in fams for t in f.tasks.values()]
    if family is not None:
        chosen = [t for t in chosen if t.family == family]
    for comp, want in (("verb", verb), ("object", object)):
        if want is None:
            continue
        vocab = {tok for t in chosen for c, tok in t.tokens.items() if c == comp} | {
            tok for f in families() for tok in f.components.get(comp, ())
        }
        if want not in vocab:
            raise ValueError(unknown_message(f"{comp} token", want, vocab))
        chosen = [t for t in chosen if t.tokens.get(comp) == want]
    return chosen
