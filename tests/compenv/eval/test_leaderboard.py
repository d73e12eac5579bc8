"""``compenv leaderboard``: a table per split, a row per agent, comparable rows only; the shipped reference rows."""

from __future__ import annotations

import json
import shutil

import pytest
from headless_browser import MISSING, find_chromium, near, open_page
from project_paths import ROOT

from compenv.cli import main
from compenv.eval import html as H
from compenv.eval.evaluation import split_info
from compenv.eval.leaderboard import build_boards, read_reports
from compenv.eval.report import EpisodeRecord, Report, ReportError
from compenv.tasks.splits import load_split

SPLIT = load_split("wm3c")


def _report(name, successes, seed=0, fingerprint=None, episodes=4, run=None, **env) -> Report:
    """A wm3c report: ``successes(task, i)`` says whether episode ``i`` of ``task`` succeeded."""
    records = [
        EpisodeRecord(t, i, seed, 1000 * seed + i, bool(successes(t, i)), 1.0, 250, None, run)
        for t in SPLIT.train + SPLIT.test
        for i in range(episodes)
    ]
    split = split_info(SPLIT, SPLIT.tasks())
    stamp = {"agent": name, "env_kwargs": {"obs_mode": "state", "action_repeat": 2, **env}, "seeds": [seed]}
    if fingerprint is not None:
        stamp.update(agent_name=name, agent_fingerprint=fingerprint)
    return Report(split, records, stamp)


def _good(t, i):
    return i < (3 if SPLIT.kinds[t] == "train" else 2)


def _poor(t, i):
    return i == 0 and SPLIT.kinds[t] == "train"


def _write(tmp_path, name, report) -> str:
    path = tmp_path / f"{name}.json"
    report.to_json(path)
    return str(path)


def test_one_row_per_agent_its_seeds_merged_and_numbers_from_the_protocol(tmp_path):
    files = [
        _write(tmp_path, "a0", _report("mine", _good, seed=0, fingerprint="sha256:aaaa")),
        _write(tmp_path, "a1", _report("mine", _good, seed=1, fingerprint="sha256:aaaa")),
        _write(tmp_path, "b", _report("mine", _poor, seed=0, fingerprint="sha256:bbbb")),  # same name, another model
        _write(tmp_path, "old", _report("old-agent", _poor)),  # written before names and fingerprints
    ]
    (board,) = build_boards(read_reports(files))
    assert [(r.name, r.fingerprint) for r in board.rows] == [
        ("mine", "sha256:aaaa"),
        ("mine", "sha256:bbbb"),
        ("old-agent", None),
    ]
    first = board.rows[0]
    assert first.report.seeds == [0, 1] and first.sources == files[:2]
    assert first.label == "mine (sha256:aaaa)" and board.rows[2].label == "old-agent"
    merged = Report.merge(read_reports(files[:2]))
    agg = merged.aggregates()
    for group in ("train", "recombination", "novel", "test"):
        assert first.groups[group]["iqm"] == pytest.approx(agg[group]["iqm"])
        assert first.groups[group]["iqm_ci"] == pytest.approx(agg[group]["iqm_ci"])
        assert first.groups[group]["mean_ci"] == pytest.approx(agg[group]["mean_ci"])
    assert first.gap["test"]["difference"] == pytest.approx(0.5 - 0.75)
    assert first.tasks["door-open"]["score"] == pytest.approx(0.5) and first.tasks["door-open"]["episodes"] == 8
    # ranked by the test tasks' IQM
    assert first.groups["test"]["iqm"] > board.rows[1].groups["test"]["iqm"]


def test_training_runs_of_one_agent_merge_as_runs_and_unnamed_ones_stay_apart(tmp_path):
    seeds = [_report("sac", _good, fingerprint=f"sha256:{s}", run=f"seed{s}") for s in (1, 2, 3)]
    files = [_write(tmp_path, f"sac{i}", r) for i, r in enumerate(seeds)]
    (board,) = build_boards(read_reports(files))
    (row,) = board.rows
    assert row.report.runs == ["seed1", "seed2", "seed3"] and row.groups["test"]["runs"] == 3
    assert row.label == "sac (3 runs)" and "seed2=sha256:2" in row.fingerprint
    assert row.groups["test"]["iqm_ci"] == pytest.approx(
        Report.merge(read_reports(files)).aggregates()["test"]["iqm_ci"]
    )
    # the same name, two fingerprints, no run names: two models, two rows
    two = [_write(tmp_path, f"m{s}", _report("sac", _good, fingerprint=f"sha256:{s}")) for s in (1, 2)]
    assert len(build_boards(read_reports(two))[0].rows) == 2


@pytest.mark.parametrize(
    ("change", "setting", "values"),
    [
        ({"obs_mode": "pixels"}, "env obs_mode", ("'state'", "'pixels'")),
        ({"action_repeat": 4}, "max_episode_steps|env action_repeat", ("2", "4")),
    ],
)
def test_rows_evaluated_otherwise_are_refused_naming_the_setting_and_both_values(tmp_path, change, setting, values):
    a = _write(tmp_path, "a", _report("a", _good, fingerprint="sha256:1"))
    b = _write(tmp_path, "b", _report("b", _good, fingerprint="sha256:2", **change))
    with pytest.raises(ReportError, match=f"rows not comparable: ({setting}) is") as err:
        build_boards(read_reports([a, b]))
    assert all(v in str(err.value) for v in values) and a in str(err.value) and b in str(err.value)


def test_another_version_of_the_split_is_refused(tmp_path):
    other = _report("b", _good, fingerprint="sha256:2")
    other.split["digest"] = "0123456789abcdef"
    files = [_write(tmp_path, "a", _report("a", _good, fingerprint="sha256:1")), _write(tmp_path, "b", other)]
    with pytest.raises(ReportError, match=f"split digest is '{SPLIT.digest}' .* but '0123456789abcdef'"):
        build_boards(read_reports(files))


def test_the_command_writes_each_split_s_files_and_never_over_someone_else_s(tmp_path, capsys):
    files = [
        _write(tmp_path, "a", _report("a", _good, fingerprint="sha256:1")),
        _write(tmp_path, "b", _report("b", _poor)),
    ]
    out = tmp_path / "boards"
    assert main(["leaderboard", *files, "--out", str(out)]) == 0
    written = sorted(p.name for p in (out / "wm3c").iterdir())
    assert written == ["leaderboard.html", "leaderboard.json", "leaderboard.md"]
    md = (out / "wm3c" / "leaderboard.md").read_text()
    for header in ("test IQM", "recombination IQM", "novel IQM", "gap test", "| door-open | recombination |"):
        assert header in md
    data = json.loads((out / "wm3c" / "leaderboard.json").read_text())
    assert data["format"] == "compenv-leaderboard/1" and [r["agent_name"] for r in data["rows"]] == ["a", "b"]
    assert data["settings"]["env obs_mode"] == "state" and data["settings"]["max_episode_steps"] == 250
    assert main(["leaderboard", *files, "--out", str(out)]) == 0  # its own files: rewritten
    (out / "wm3c" / "notes.txt").write_text("mine")
    capsys.readouterr()
    with pytest.raises(SystemExit):
        main(["leaderboard", *files, "--out", str(out)])
    assert "notes.txt" in capsys.readouterr().err
    assert (out / "wm3c" / "notes.txt").read_text() == "mine"


def test_a_split_name_that_is_no_folder_name_is_refused(tmp_path):
    from compenv.eval.leaderboard import write_leaderboards

    report = _report("a", _good)
    report.split["name"] = "../elsewhere"
    with pytest.raises(ReportError, match="split name '../elsewhere' cannot name a folder"):
        write_leaderboards([report], tmp_path / "out")
    assert not (tmp_path / "elsewhere").exists() and not (tmp_path / "out").exists()


@pytest.mark.parametrize(("reports_dir", "board_dir"), [("wm3c", "."), ("wm3c-state", "state")])
def test_the_shipped_reference_rows_render_to_the_committed_table(tmp_path, monkeypatch, reports_dir, board_dir):
    """leaderboards/[state/]wm3c/ is what the command makes from leaderboards/reports/wm3c[-state]/*.json."""
    reports = sorted((ROOT / "leaderboards" / "reports" / reports_dir).glob("*.json"))
    names = {Report.from_json(p).stamp.get("agent") for p in reports}
    assert {"expert", "random"} <= names
    monkeypatch.chdir(ROOT)  # the table names its sources relative to the repository
    out = tmp_path / "lb"
    assert main(["leaderboard", *(str(p.relative_to(ROOT)) for p in reports), "--out", str(out)]) == 0
    committed = ROOT / "leaderboards" / board_dir / "wm3c" / "leaderboard.md"
    assert (out / "wm3c" / "leaderboard.md").read_text() == committed.read_text()
    board = json.loads((out / "wm3c" / "leaderboard.json").read_text())
    expert = next(r for r in board["rows"] if r["agent_name"] == "expert")
    rand = next(r for r in board["rows"] if r["agent_name"] == "random")
    assert expert["groups"]["train"]["mean"] > 0.8 > 0.2 > rand["groups"]["train"]["mean"]
    assert f"]({committed.relative_to(ROOT / 'leaderboards')})" in (ROOT / "leaderboards" / "README.md").read_text()
    assert "leaderboards/wm3c/leaderboard.md" in (ROOT / "README.md").read_text()


@pytest.mark.skipif(find_chromium() is None, reason=MISSING)
def test_chromium_loads_the_leaderboard_without_console_errors(tmp_path):
    solved = _write(tmp_path, "a", _report("solver", lambda t, i: True, fingerprint="sha256:1"))
    out = tmp_path / "boards"
    assert main(["leaderboard", solved, "--out", str(out)]) == 0
    page = out / "wm3c" / "leaderboard.html"
    shutil.copy(page, tmp_path / "page.html")
    console, pixels = open_page(page)
    assert console == [], console
    # the per-task cells: one per task, coloured by the score (all 1: viridis' yellow)
    assert near(pixels, H.colour(1.0)).sum() > 20 * 60 * 15, "the per-task cells are not drawn"
