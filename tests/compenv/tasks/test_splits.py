"""Splits: the paper's split, the systematic split, validation of broken files, generation."""

from __future__ import annotations

from collections import Counter

import pytest
import yaml

import compenv
from compenv.cli import main as cli_main
from compenv.tasks.splits import SplitError, load_split, parse_split

RECOMBINATIONS = [
    "faucet-close",
    "coffee-push",
    "handle-press",
    "drawer-close",
    "window-open",
    "door-open",
    "plate-slide",
]


def test_wm3c_split_is_the_papers():
    split = load_split("wm3c")
    assert len(split.train) == 18 and len(split.test) == 9
    assert [t for t in split.test if split.kind(t) == "recombination"] == RECOMBINATIONS
    assert split.kind("handle-press-side") == "novel"
    assert dict(split.novel_tokens["handle-press-side"]) == {"verb": "press-side"}
    assert dict(split.novel_tokens["coffee-button"]) == {"object": "coffee-button"}
    assert split.kind("box-close") == "train" and split.phase("box-close") == "train"
    assert split.kind("reach") is None and split.phase("reach") is None
    assert [t.name for t in split.tasks("test")] == list(split.test)
    assert len(split.digest) == 16


def test_systematic_split_covers_all_tasks_and_supports_every_recombination_token_twice():
    split = load_split("systematic")
    assert len(set(split.train) | set(split.test)) == 50
    train = [compenv.get_task(t) for t in split.train]
    for name in split.test:
        spec = compenv.get_task(name)
        support = {c: sum(t.tokens[c] == tok for t in train) for c, tok in spec.tokens.items()}
        if split.kind(name) == "recombination":
            assert min(support.values()) >= 2, (name, support)
        else:  # exactly one novel token, the other seen
            assert sorted(support.values())[0] == 0 and sorted(support.values())[1] >= 1, (name, support)
    assert set(compenv.available_splits()) >= {"wm3c", "systematic"}


def test_digest_ignores_order_and_name_but_not_content(write_split):
    base = yaml.safe_load(load_split("wm3c").to_yaml())
    shuffled = dict(base, name="other", train=list(reversed(base["train"])), test=list(reversed(base["test"])))
    assert parse_split(shuffled).digest == load_split("wm3c").digest
    changed = dict(base, train=[t for t in base["train"] if t != "soccer"])
    assert parse_split(changed).digest != load_split("wm3c").digest
    # a written split loads back to the same content
    path = write_split(load_split("wm3c").to_yaml())
    assert load_split(path).digest == load_split("wm3c").digest


@pytest.mark.parametrize(
    ("train", "test", "message"),
    [
        (
            ["door-close", "window-open", "door-opne"],
            "{task: door-open, kind: recombination}",
            "task 'door-opne' in train: unknown task of family 'metaworld' (did you mean 'door-open'",
        ),
        (
            ["door-close", "window-open", "door-open"],
            "{task: door-open, kind: recombination}",
            "task 'door-open': in both train and test",
        ),
        (
            ["door-close", "door-close", "window-open"],
            "{task: door-open, kind: recombination}",
            "task 'door-close': listed 2 times in train (duplicate)",
        ),
        (
            ["door-close"],
            "{task: door-open, kind: recombination}",
            "task 'door-open': recombination whose verb token 'open' never appears in train",
        ),
        (
            ["handle-press", "window-open"],
            "{task: handle-press-side, kind: novel, novel: {verb: press}}",
            "task 'handle-press-side': novel verb 'press' is not the task's verb token 'press-side'",
        ),
        (
            ["handle-press-side", "window-open"],
            "{task: handle-press-side-x, kind: novel}",
            "task 'handle-press-side-x' in test: unknown task",
        ),
        (
            ["button-press", "coffee-pull"],
            "{task: coffee-button, kind: novel, novel: {verb: press}}",
            "task 'coffee-button': novel verb token 'press' does appear in train (in button-press)",
        ),
        (
            ["door-close", "window-open"],
            "{task: door-open, kind: unseen}",
            "task 'door-open' in test: kind 'unseen' is not one of recombination, novel",
        ),
        (
            ["push", "plate-slide"],
            "{task: push-back, kind: recombination}",
            "task 'push-back': recombination with the same tokens {'verb': 'push', 'object': 'puck'} "
            "as train task 'push'",
        ),
    ],
)
def test_broken_split_files_name_the_file_the_task_and_the_rule(write_split, train, test, message):
    path = write_split(f"name: broken\nfamily: metaworld\ntrain: {train}\ntest:\n  - {test}\n")
    with pytest.raises(SplitError) as err:
        load_split(path)
    assert str(path) in str(err.value)
    assert message in str(err.value)


def test_every_problem_of_a_file_is_reported_at_once(write_split):
    path = write_split(
        "name: broken\nfamily: metaworld\ntrain: [door-close, door-close]\n"
        "test:\n  - {task: door-open, kind: recombination}\n  - {task: door-open, kind: recombination}\n"
    )
    with pytest.raises(SplitError) as err:
        load_split(path)
    text = str(err.value)
    assert "listed 2 times in train" in text and "listed 2 times in test" in text and "'open' never appears" in text


def test_malformed_files_get_clear_errors(write_split, tmp_path):
    with pytest.raises(SplitError, match="missing key 'test'"):
        load_split(write_split("name: x\nfamily: metaworld\ntrain: [push]\n"))
    with pytest.raises(SplitError, match="unknown family 'metaword'"):
        load_split(write_split("name: x\nfamily: metaword\ntrain: [push]\ntest: [push]\n"))
    with pytest.raises(SplitError, match="not valid YAML"):
        load_split(write_split("name: [x\n"))
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_split(tmp_path / "nope.yaml")
    with pytest.raises(ValueError, match="Did you mean 'wm3c'"):
        load_split("wm3")


def test_leave_combinations_out_is_seeded_and_valid():
    a = compenv.leave_combinations_out(3, seed=0)
    assert a == compenv.leave_combinations_out(3, seed=0)
    assert any(compenv.leave_combinations_out(3, seed=s).test != a.test for s in range(1, 5))
    combos = {tuple(compenv.get_task(t).tokens.values()) for t in a.test}
    assert len(combos) == 3
    train = [compenv.get_task(t) for t in a.train]
    # every task with a held-out combination is in test, and each token keeps >= 2 train tasks
    assert not any(tuple(t.tokens.values()) in combos for t in train)
    counts = Counter((c, tok) for t in train for c, tok in t.tokens.items())
    for name in a.test:
        assert all(counts[(c, tok)] >= 2 for c, tok in compenv.get_task(name).tokens.items())
    assert all(a.kind(t) == "recombination" for t in a.test)


def test_leave_combinations_out_refuses_the_impossible():
    with pytest.raises(ValueError, match="can be held out"):
        compenv.leave_combinations_out(40, seed=0)
    with pytest.raises(ValueError, match="n_combinations must be >= 1"):
        compenv.leave_combinations_out(0)
    with pytest.raises(ValueError, match="unknown task"):
        compenv.leave_combinations_out(1, pool=["push", "dor-open"])


def test_check_split_command(write_split, tiny_split, capsys):
    assert cli_main(["check-split", str(tiny_split), "wm3c"]) == 0
    out = capsys.readouterr().out
    assert "split 'tiny' (metaworld), 2 train, 1 recombination, 0 novel" in out
    assert load_split("wm3c").digest in out
    broken = write_split(
        "name: b\nfamily: metaworld\ntrain: [door-close]\ntest: [{task: door-open, kind: recombination}]\n"
    )
    assert cli_main(["check-split", str(broken)]) == 1
    assert "'open' never appears in train" in capsys.readouterr().err
