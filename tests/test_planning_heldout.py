"""scripts/planning_heldout.py: the tables of the held-out planning comparison, from its data file."""

from __future__ import annotations

import itertools

import pytest
from project_paths import ROOT, load_script


@pytest.fixture(scope="module")
def script():
    return load_script("scripts/planning_heldout.py")


# two seeds x two draws; train tasks a, b; one test task u. score = base[policy] + seed/10 + draw/100 (+ task)
BASE = {"actor": 0.5, "plan": 0.4, "constant": 0.6}
TASK = {"a": 0.0, "b": 0.2, "u": -0.3}


def _score(seed, draw, task, policy):
    if policy == "constant":  # the reference does not depend on the seed
        seed = 0
    return BASE[policy] + seed / 10 + draw / 100 + TASK[task] + (0.5 if (policy, task) == ("plan", "u") else 0.0)


def _write(path, rows=None):
    if rows is None:
        rows = [
            (s, d, "test" if t == "u" else "train", t, p, _score(s, d, t, p))
            for s, d, t, p in itertools.product((1, 2), (3, 4), TASK, BASE)
        ]
    path.write_text("seed,draw,phase,task,policy,score\n" + "".join(",".join(map(str, r)) + "\n" for r in rows))
    return path


def test_the_tables_are_the_means_and_paired_differences_of_the_file(script, tmp_path):
    cells = script.read_scores(_write(tmp_path / "s.csv"))
    table = script.per_draw(cells)
    # draw 3, actor, train: mean over seeds 1, 2 of mean over tasks a (0), b (0.2) of 0.5 + s/10 + 0.03
    assert table[3]["actor"]["train"] == pytest.approx(0.5 + 0.15 + 0.03 + 0.1)
    assert table[4]["plan"]["test"] == pytest.approx(0.4 + 0.15 + 0.04 - 0.3 + 0.5)
    assert table[4]["constant"]["train"] == pytest.approx(0.6 + 0.04 + 0.1)
    # plan - actor: -0.1 on every train pair; +0.4 on every unseen one
    train = script.difference(cells, "plan", "actor", "train")
    assert train["mean"] == pytest.approx(-0.1) and train["ci_seeds"] == pytest.approx((-0.1, -0.1))
    assert (train["pairs"], train["above"], train["below"]) == (8, 0, 8)
    unseen = script.difference(cells, "plan", "actor", "test")
    assert unseen["mean"] == pytest.approx(0.4) and (unseen["pairs"], unseen["above"]) == (4, 4)
    # actor - constant differs by seed: -0.1 + s/10, i.e. 0.0 and +0.1; the interval spans both
    spread = script.difference(cells, "actor", "constant", "train")
    assert spread["per_seed"] == {1: pytest.approx(0.0), 2: pytest.approx(0.1)}
    assert spread["ci_seeds"][0] == pytest.approx(0.0) and spread["ci_seeds"][1] == pytest.approx(0.1)
    assert (spread["above"], spread["below"]) == (4, 0)  # seed 1's four pairs are exactly 0
    text = script.markdown(cells)
    assert "| 3 | 0.780 / " in text and "| plan - actor | unseen | +0.400 [+0.400, +0.400] |" in text


def test_the_figure_is_drawn_and_bad_files_are_refused(script, tmp_path, capsys):
    data = _write(tmp_path / "s.csv")
    png = tmp_path / "f.png"
    assert script.main([str(data), "--figure", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    before = png.read_bytes()
    assert script.main([str(data), "--figure", str(png)]) == 2  # an existing file is kept
    assert "pass --force" in capsys.readouterr().err and png.read_bytes() == before
    bad = _write(tmp_path / "bad.csv", [(1, 3, "train", "a", "greedy", 0.5)])
    assert script.main([str(bad)]) == 2 and "policy 'greedy'" in capsys.readouterr().err
    missing = _write(tmp_path / "missing.csv", [(1, 3, "train", "a", "actor", 0.5)])
    assert script.main([str(missing)]) == 2 and "tasks differ or are missing" in capsys.readouterr().err


def test_the_shipped_data_file_holds_every_cell(script):
    cells = script.read_scores(ROOT / "docs" / "agent" / "planning-heldout.csv")
    seeds, draws = script._axes(cells)
    assert draws == [12, 13, 15] and len(seeds) >= 2
    assert all(len(cells[s, d, "train", "actor"]) == 24 and len(cells[s, d, "test", "plan"]) == 3
               for s in seeds for d in draws)  # fmt: skip


def test_the_baseline_is_compared_policy_by_policy_over_the_seeds_both_files_hold(script, tmp_path, capsys):
    ours = _write(tmp_path / "ours.csv")
    # the baseline: seeds 1, 2 and 7 (7 has no WM3C run); below WM3C by 0.1 with the actor, by seed/10 with the plan
    shift = {"actor": lambda s: 0.1, "plan": lambda s: s / 10, "constant": lambda s: 0.0}
    rows = [
        (s, d, "test" if t == "u" else "train", t, p, _score(s, d, t, p) - shift[p](s))
        for s, d, t, p in itertools.product((1, 2, 7), (3, 4), TASK, BASE)
    ]
    theirs = _write(tmp_path / "theirs.csv", rows)
    cells, base = script.read_scores(ours), script.read_scores(theirs)
    actor = script.difference(cells, "actor", "actor", "test", against=base)
    assert actor["per_seed"] == {1: pytest.approx(0.1), 2: pytest.approx(0.1)} and actor["pairs"] == 4
    plan = script.difference(cells, "plan", "plan", "train", against=base)
    assert plan["mean"] == pytest.approx(0.15) and plan["ci_seeds"] == pytest.approx((0.1, 0.2))
    assert (plan["pairs"], plan["above"], plan["below"]) == (8, 8, 0)
    png = tmp_path / "f.png"
    assert script.main([str(ours), "--baseline", str(theirs), "--figure", str(png)]) == 0
    out = capsys.readouterr().out
    assert "WM3C minus the baseline, paired over seeds 1, 2:" in out
    assert "| plan: WM3C - baseline | train | +0.150 [+0.100, +0.200] | +0.100, +0.200 |" in out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    other = _write(tmp_path / "other.csv", [(1, 9, r[2], r[3], r[4], r[5]) for r in rows if r[0] == 1 and r[1] == 3])
    assert script.main([str(ours), "--baseline", str(other)]) == 2
    assert "no seeds in common, or other draws" in capsys.readouterr().err
    names = ["--name", "24k steps", "--baseline-name", "12k steps"]  # two budgets of one agent's runs
    assert script.main([str(ours), "--baseline", str(theirs), *names]) == 0
    out = capsys.readouterr().out
    assert "24k steps minus 12k steps, paired over seeds 1, 2:" in out and "WM3C" not in out
    assert "| plan: 24k steps - 12k steps | train | +0.150 [+0.100, +0.200] | +0.100, +0.200 |" in out
    renamed = _write(tmp_path / "renamed.csv", [(*r[:3], "v" if r[3] == "u" else r[3], *r[4:]) for r in rows])
    assert script.main([str(ours), "--baseline", str(renamed)]) == 2
    assert "seed 1, draw 3, test: the two files' tasks differ" in capsys.readouterr().err


def test_the_shipped_baseline_file_pairs_with_wm3cs(script):
    cells = script.read_scores(ROOT / "docs" / "agent" / "planning-heldout.csv")
    base = script.read_scores(ROOT / "docs" / "agent" / "token-baseline-heldout.csv")
    assert script._axes(base)[1] == [12, 13, 15] and set(script._axes(base)[0]) <= set(script._axes(cells)[0])
    for key, scores in base.items():  # the same tasks, and the same references (each task's best constant)
        assert scores.keys() == cells[key].keys()
        if key[3] == "constant":
            assert scores == pytest.approx(cells[key], abs=1e-6)
