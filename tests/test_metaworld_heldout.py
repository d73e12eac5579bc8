"""scripts/metaworld_heldout.py: one run's rows from its reports, and the held-out tables from the rows."""

from __future__ import annotations

import json

import pytest
from project_paths import load_script

import compenv


@pytest.fixture(scope="module")
def script():
    return load_script("scripts/metaworld_heldout.py")


def _report(path, successes: dict[str, tuple[int, int]]):
    """A report file of the wm3c split: ``{task: (successes, episodes)}``, the successes first."""
    split = compenv.load_split("wm3c")
    specs = {s.name: s for s in split.tasks(None)}
    episodes = [
        {
            "task": task,
            "episode": ep,
            "seed": 0,
            "reset_seed": ep,
            "success": ep < k,
            "episode_return": 1.0,
            "length": 500,
            "first_success_step": 1 if ep < k else None,
            "run": "r",
        }
        for task, (k, n) in successes.items()
        for ep in range(n)
    ]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(
        json.dumps(
            {
                "format": "compenv-report/1",
                "stamp": {"agent": "t", "env_kwargs": {"obs_mode": "state"}, "privileged": False, "seeds": [0]},
                "split": {
                    "name": split.name,
                    "digest": split.digest,
                    "family": split.family,
                    "kinds": {t: split.kind(t) for t in successes},
                    "tokens": {t: dict(specs[t].tokens) for t in successes},
                },
                "episodes": episodes,
            }
        )
    )
    return path


# agent, seed: periodic (step: {task: (k, 5)}), fresh ({task: (k, 20)})
RUNS = {
    ("x", 10): (
        {4000: {"button-press": 0, "door-close": 4}, 8000: {"button-press": 5, "door-close": 3}},
        {"button-press": 18, "door-close": 17},
    ),
    ("x", 11): (
        {4000: {"button-press": 1, "door-close": 1}, 8000: {"button-press": 2, "door-close": 5}},
        {"button-press": 4, "door-close": 20},
    ),
    ("y", 10): (
        {4000: {"button-press": 4, "door-close": 5}, 8000: {"button-press": 3, "door-close": 5}},
        {"button-press": 10, "door-close": 20},
    ),
    ("y", 11): (
        {4000: {"button-press": 0, "door-close": 0}, 8000: {"button-press": 0, "door-close": 1}},
        {"button-press": 0, "door-close": 2},
    ),
}


def _rows(script, tmp_path):
    rows = []
    for (agent, seed), (evals, fresh) in RUNS.items():
        run = tmp_path / f"{agent}-{seed}"
        for step, cells in evals.items():
            _report(run / "evals" / f"step{step}-train.json", {t: (k, 5) for t, k in cells.items()})
        _report(run / "evals" / "step8000-test.json", {"handle-press": (seed - 9, 5), "door-open": (0, 5)})
        _report(tmp_path / f"fresh-{agent}-{seed}.json", {t: (k, 20) for t, k in fresh.items()})
        out = tmp_path / f"rows-{agent}-{seed}.csv"
        assert (
            script.main(
                [
                    "rows",
                    "--agent",
                    agent,
                    "--seed",
                    str(seed),
                    "--run",
                    str(run),
                    "--fresh",
                    str(tmp_path / f"fresh-{agent}-{seed}.json"),
                    "--out",
                    str(out),
                ]
            )
            == 0
        )
        rows += script.read_rows(out)
    return rows


def test_rows_keep_every_evaluation_and_the_fresh_scores(script, tmp_path):
    rows = _rows(script, tmp_path)
    # per run: 2 periodic train evaluations x 2 tasks, 1 test evaluation x 2 tasks, 2 fresh
    assert len(rows) == 4 * (4 + 2 + 2)
    fresh = {(r["agent"], r["seed"], r["task"]): r["success"] for r in rows if r["source"] == "fresh"}
    assert fresh[("x", 10, "button-press")] == pytest.approx(0.9)
    assert fresh[("y", 11, "door-close")] == pytest.approx(0.1)
    assert {r["step"] for r in rows if r["source"] == "fresh"} == {8000}  # the run's last evaluation
    assert {r["episodes"] for r in rows if r["source"] == "fresh"} == {20}


def test_the_tables_count_seeds_first_successes_and_the_paired_gap(script, tmp_path):
    rows = _rows(script, tmp_path)
    cells = script._cells(rows)
    assert script.first_at(cells["x"][10]["eval"], "button-press", 0.8) == 8000
    assert script.first_at(cells["x"][10]["eval"], "door-close", 0.8) == 4000
    assert script.first_at(cells["y"][11]["eval"], "button-press", 0.8) is None
    text = script.markdown(rows, 0.8, "x", "y")
    assert "| x | **1 of 2 seeds** |" in text  # x seed 10: 0.90 and 0.85; x seed 11: 0.20
    assert "| y | **0 of 2 seeds** |" in text  # y seed 10: 0.50 on button-press
    assert (
        "| x | 11 | button-press 0.20, door-close 1.00 | no | button-press never, door-close 8000 "
        "| 0.20 (8000, 2 tasks) |" in text
    )
    gap = script.paired(cells, "x", "y")
    # seed 10: (0.9 + 0.85) / 2 - (0.5 + 1.0) / 2 = 0.125; seed 11: (0.2 + 1.0) / 2 - (0 + 0.1) / 2 = 0.55
    assert gap["per_seed"] == pytest.approx([0.125, 0.55])
    assert gap["mean"] == pytest.approx(0.3375)
    lo, hi = gap["ci"]
    assert lo == pytest.approx(0.125) and hi == pytest.approx(0.55)  # two seeds: the interval spans both


def test_a_fresh_report_of_test_tasks_and_an_existing_out_are_refused(script, tmp_path, capsys):
    run = tmp_path / "run"
    _report(run / "evals" / "step4000-train.json", {"button-press": (1, 5)})
    wrong = _report(tmp_path / "fresh.json", {"handle-press": (1, 20)})
    out = tmp_path / "rows.csv"
    args = ["rows", "--agent", "x", "--seed", "1", "--run", str(run), "--out", str(out)]
    assert script.main([*args, "--fresh", str(wrong)]) == 2
    assert "handle-press is a recombination task, read as a train evaluation" in capsys.readouterr().err
    assert not out.exists()
    out.write_text("mine\n")
    good = _report(tmp_path / "fresh2.json", {"button-press": (1, 20)})
    assert script.main([*args, "--fresh", str(good)]) == 2
    assert "exists" in capsys.readouterr().err and out.read_text() == "mine\n"


def test_the_figure_is_drawn(script, tmp_path):
    out = script.figure(_rows(script, tmp_path), tmp_path / "curves.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_final_test_report_is_the_test_evaluation_at_the_last_step(script, tmp_path, capsys):
    run = tmp_path / "run"
    for step in (4000, 8000):
        _report(run / "evals" / f"step{step}-train.json", {"button-press": (1, 5)})
    fresh = _report(tmp_path / "fresh.json", {"button-press": (3, 20)})
    test = _report(tmp_path / "test.json", {"handle-press": (7, 10), "door-open": (2, 10)})
    rows = script.run_rows("x", 1, run, fresh, test)
    tests = {r["task"]: (r["step"], r["episodes"], r["success"]) for r in rows if r["phase"] == "test"}
    assert tests == {"handle-press": (8000, 10, pytest.approx(0.7)), "door-open": (8000, 10, pytest.approx(0.2))}
    assert "| 0.45 (8000, 2 tasks) |" in script.markdown(rows)
    _report(run / "evals" / "step8000-test.json", {"handle-press": (1, 5)})  # one there already
    with pytest.raises(ValueError, match="has a test evaluation at its last step 8000 already"):
        script.run_rows("x", 1, run, fresh, test)
