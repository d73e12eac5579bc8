"""Split validation: every rule of ``parse_split`` on a case that breaks it alone, with its exact message.

A split error lists every broken rule, one line each, under ``SOURCE: invalid split:``; these
tests compare the whole list, so a rule that is skipped, reported twice, or cut short is seen.
"""

from __future__ import annotations

import pytest

from compenv.tasks.splits import SplitError, parse_split

TRAIN = ["door-close", "window-open"]  # verbs close, open; objects door, window
RECOMBINATION = {"task": "door-open", "kind": "recombination"}


def _split(**changes):
    data = {"name": "s", "family": "metaworld", "train": list(TRAIN), "test": [dict(RECOMBINATION)]}
    data.update(changes)
    return {k: v for k, v in data.items() if v is not None}


def _problems(data) -> list[str]:
    with pytest.raises(SplitError) as err:
        parse_split(data, source="s.yaml")
    head, *lines = str(err.value).split("\n")
    assert head == "s.yaml: invalid split:"
    assert all(line.startswith("  - ") for line in lines), lines
    return [line[4:] for line in lines]


CASES = {
    "not a mapping": (["door-open"], ["a split is a mapping with keys name, family, train, test"]),
    "missing keys": ({"name": "s"}, ["missing key 'family'", "missing key 'train'", "missing key 'test'"]),
    "unknown key": (
        _split(bogus=1),
        ["unknown keys ['bogus']; allowed: ['description', 'family', 'name', 'source', 'test', 'train']"],
    ),
    "empty train": (_split(train=[]), ["'train' must be a non-empty list of task names"]),
    "train not a list": (_split(train="door-close"), ["'train' must be a non-empty list of task names"]),
    "empty test": (_split(test=[]), ["'test' must be a non-empty list of {task, kind[, novel]} entries"]),
    "test not a list": (
        _split(test={"task": "door-open"}),
        ["'test' must be a non-empty list of {task, kind[, novel]} entries"],
    ),
    "unknown task with a hint": (
        _split(train=[*TRAIN, "window-opn"]),
        [
            "task 'window-opn' in train: unknown task of family 'metaworld' "
            "(did you mean 'window-open', 'window-close', 'door-open'?)"
        ],
    ),
    "unknown task without a hint": (
        _split(train=[*TRAIN, "qqqqqqqq"]),
        ["task 'qqqqqqqq' in train: unknown task of family 'metaworld'"],
    ),
    "duplicate in train": (
        _split(train=[*TRAIN, "door-close"]),
        ["task 'door-close': listed 2 times in train (duplicate)"],
    ),
    "test entry as a bare name has no kind": (
        _split(test=["door-open"]),
        ["task 'door-open' in test: kind None is not one of recombination, novel"],
    ),
    "every bad test entry is reported": (
        _split(test=[5, {"task": "door-open", "kind": "bogus"}, "drawer-open"]),
        [
            "test entry #1: must be a mapping with 'task' and 'kind'",
            "task 'door-open' in test: kind 'bogus' is not one of recombination, novel",
            "task 'drawer-open' in test: kind None is not one of recombination, novel",
        ],
    ),
    "unknown key in a test entry": (
        _split(test=[{**RECOMBINATION, "why": "x"}]),
        ["task 'door-open' in test: unknown keys ['why']; allowed: task, kind, novel"],
    ),
    "novel not a mapping": (
        _split(test=[{"task": "drawer-close", "kind": "novel", "novel": "drawer"}, RECOMBINATION]),
        ["task 'drawer-close' in test: 'novel' must map a component to the novel token"],
    ),
    "the entries after a bad 'novel' are still checked": (
        _split(
            test=[
                {"task": "drawer-close", "kind": "novel", "novel": "drawer"},
                {"task": "drawer-open", "kind": "recombination"},
            ]
        ),
        [
            "task 'drawer-close' in test: 'novel' must map a component to the novel token",
            "task 'drawer-open': recombination whose object token 'drawer' never appears in train "
            "(mark it novel with novel: {object: drawer}, or train on a task with that token)",
        ],
    ),
    "novel with two novel tokens": (
        _split(
            test=[
                RECOMBINATION,
                {"task": "button-press", "kind": "novel", "novel": {"verb": "press", "object": "button"}},
            ]
        ),
        [
            "task 'button-press': a novel task holds one novel token, this one names 2 "
            "({'verb': 'press', 'object': 'button'}): test one unseen token at a time"
        ],
    ),
    "duplicate in test": (
        _split(test=[RECOMBINATION, RECOMBINATION]),
        ["task 'door-open': listed 2 times in test (duplicate)"],
    ),
    "in train and test": (
        _split(test=[RECOMBINATION, {"task": "door-close", "kind": "recombination"}]),
        [
            "task 'door-close': in both train and test",
            "task 'door-close': recombination with the same tokens {'verb': 'close', 'object': 'door'} as train "
            "task 'door-close': that combination is not unseen",
        ],
    ),
    "recombination with a novel token named": (
        _split(test=[{**RECOMBINATION, "novel": {"verb": "open"}}]),
        ["task 'door-open': a recombination has no novel token, but 'novel' is {'verb': 'open'}"],
    ),
    "recombination of an unseen token": (
        _split(test=[{"task": "drawer-close", "kind": "recombination"}]),
        [
            "task 'drawer-close': recombination whose object token 'drawer' never appears in train "
            "(mark it novel with novel: {object: drawer}, or train on a task with that token)"
        ],
    ),
    "recombination of a train task's tokens": (
        _split(train=["push", "door-close"], test=[{"task": "push-wall", "kind": "recombination"}]),
        [
            "task 'push-wall': recombination with the same tokens {'verb': 'push', 'object': 'puck'} as train "
            "task 'push': that combination is not unseen"
        ],
    ),
    "novel without its token": (
        _split(test=[{"task": "drawer-close", "kind": "novel"}]),
        [
            "task 'drawer-close': a novel task must name its novel token, e.g. novel: {verb: ...}",
            "task 'drawer-close': its object token 'drawer' never appears in train but is not named in 'novel'",
        ],
    ),
    "novel component unknown": (
        _split(test=[{"task": "drawer-close", "kind": "novel", "novel": {"colour": "red", "object": "drawer"}}]),
        ["task 'drawer-close': novel component 'colour' is not one of verb, object"],
    ),
    "novel token not the task's": (
        _split(test=[{"task": "drawer-close", "kind": "novel", "novel": {"object": "window"}}]),
        ["task 'drawer-close': novel object 'window' is not the task's object token 'drawer'"],
    ),
    "novel token seen in train": (
        _split(test=[{"task": "door-open", "kind": "novel", "novel": {"verb": "open"}}]),
        ["task 'door-open': novel verb token 'open' does appear in train (in window-open)"],
    ),
}


@pytest.mark.parametrize("case", list(CASES))
def test_each_rule_reports_exactly_its_problem(case):
    data, problems = CASES[case]
    assert _problems(data) == problems


def test_unknown_family_names_the_families():
    (problem,) = _problems(_split(family="metaworl"))
    assert problem.startswith("unknown family 'metaworl'") and "metaworld" in problem


def test_a_valid_split_keeps_its_tasks_kinds_and_novel_tokens():
    novel = {"task": "drawer-close", "kind": "novel", "novel": {"object": "drawer"}}
    split = parse_split(_split(test=[RECOMBINATION, novel], description="  two tests  "), "s.yaml")
    assert split.name == "s" and split.family == "metaworld" and split.source == "s.yaml"
    assert split.train == ("door-close", "window-open") and split.test == ("door-open", "drawer-close")
    assert dict(split.kinds) == {
        "door-close": "train",
        "window-open": "train",
        "door-open": "recombination",
        "drawer-close": "novel",
    }
    assert {t: dict(n) for t, n in split.novel_tokens.items()} == {"drawer-close": {"object": "drawer"}}
    assert split.description == "two tests"
    # the digest is of the content: the same split gives the same digest, another split another
    again = parse_split(_split(test=[RECOMBINATION, novel]), "other.yaml")
    assert again.digest == split.digest
    assert again.description == ""  # none given
    assert parse_split(_split(), "s.yaml").digest != split.digest
