"""``compenv report --html``: one self-contained page, loaded in a real headless Chromium."""

from __future__ import annotations

import re

import numpy as np
import pytest
from headless_browser import MISSING, dump_dom, find_chromium, near, open_page

from compenv.cli import main
from compenv.eval import html as H
from compenv.eval.evaluation import split_info
from compenv.eval.report import EpisodeRecord, Report
from compenv.tasks.splits import load_split

needs_chromium = pytest.mark.skipif(find_chromium() is None, reason=MISSING)
#: Viridis at 1 and at 0: the heatmap's cells of the report below (train tasks all solved, test tasks none).
YELLOW, PURPLE = H.colour(1.0), H.colour(0.0)


def _report(agent: str = "html-agent", episodes: int = 3) -> Report:
    """Every wm3c task, ``episodes`` each: the train tasks always solved, the test tasks never."""
    split = load_split("wm3c")
    records = [
        EpisodeRecord(t, i, 0, i, split.kinds[t] == "train", 1.0, 250, 3 if split.kinds[t] == "train" else None)
        for t in split.train + split.test
        for i in range(episodes)
    ]
    data = split_info(split, split.tasks())
    stamp = {"agent": agent, "agent_name": agent, "env_kwargs": {"obs_mode": "state"}, "seeds": [0]}
    return Report(data, records, stamp)


@pytest.fixture(scope="module")
def html_page(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("html")
    report = _report()
    report.to_json(tmp / "r.json")
    assert main(["report", str(tmp / "r.json"), "--out", str(tmp / "out"), "--html"]) == 0
    return tmp / "out" / "report.html", report


def test_the_page_holds_everything_and_fetches_nothing(html_page):
    path, report = html_page
    text = path.read_text()
    for section in ("heatmap", "tasks", "tokens"):
        assert f'id="{section}"' in text
    # hover details: every task's bar and dot carry its numbers, and so does each heatmap cell
    for task in report.tasks:
        assert text.count(f'data-detail="{task} (') >= 2, task
    pairs = {(tokens["verb"], tokens["object"]) for tokens in report.split["tokens"].values()}
    assert text.count('class="heat"') == len(pairs) == 26  # push and push-back share (push, puck)
    assert "<script>" in text and "<style>" in text
    # nothing from elsewhere: no external script, style, image, font or import (the SVG namespace is no fetch)
    assert not re.search(r"<script[^>]+src=|<link|<img|@import|url\(", text)
    assert not [u for u in re.findall(r"https?://[^\s\"'<>]+", text) if u != "http://www.w3.org/2000/svg"]
    stamp = report.stamp
    assert f"{stamp['agent_name']}" in text and "env_kwargs" in text


@needs_chromium
def test_chromium_loads_the_report_without_console_errors_and_shows_the_heatmap(html_page):
    path, report = html_page
    console, pixels = open_page(path)
    assert console == [], f"console messages: {console}"
    yellow, purple = near(pixels, YELLOW), near(pixels, PURPLE)
    # the heatmap is the page's first figure: its cells (46 px squares) are in the first window-full,
    # yellow for the solved train tasks, purple for the unsolved test tasks
    cell = 46 * 46
    assert yellow.sum() > 10 * cell * 0.6, f"{yellow.sum()} yellow pixels: no heatmap of solved tasks"
    assert purple.sum() > 4 * cell * 0.6, f"{purple.sum()} purple pixels: no heatmap of unsolved tasks"
    rows, cols = np.nonzero(yellow | purple)
    assert rows.min() > 40 and cols.min() > 60, "the heatmap's cells sit right of its labels, under the title"


@needs_chromium
def test_hovering_a_heatmap_cell_shows_its_details(html_page, tmp_path):
    """The page's own script: a pointer over a cell fills the detail box with the cell's numbers."""
    path, _ = html_page
    hover = (
        "<script>var cell = document.querySelector('rect.heat'); var box = cell.getBoundingClientRect();"
        "cell.dispatchEvent(new MouseEvent('mousemove', {bubbles: true, clientX: box.x + 5, clientY: box.y + 5}));"
        "</script></body>"
    )
    page = tmp_path / "hover.html"
    page.write_text(path.read_text().replace("</body>", hover))
    dom = dump_dom(page)
    detail = dom[dom.index('id="detail"') :]
    assert "display: block" in detail[:200], detail[:200]
    assert "box-close (train): success 1.000 [0.439, 1.000], 3 episodes" in detail[:400]


@needs_chromium
def test_the_console_check_sees_an_error(tmp_path):
    """The browser check fails a page whose script throws (so that a clean console means something)."""
    page = tmp_path / "broken.html"
    page.write_text(H.page("broken", "<p>x</p><script>notDefinedAnywhere();</script>"))
    console, _ = open_page(page, width=400, height=300)
    assert any("notDefinedAnywhere" in line for line in console), console


def test_token_intervals_come_from_the_protocol_s_bootstrap():
    import numpy as np

    from compenv.eval.report_html import token_intervals
    from compenv.eval.stats import percentile_ci, stratified_bootstrap

    split = load_split("wm3c")
    # door tasks: door-open (recombination) half solved, door-close/lock/unlock (train) by episode index
    records = [
        EpisodeRecord(t, i, 0, i, (i + len(t)) % 3 == 0, 1.0, 250, None)
        for t in split.train + split.test
        for i in range(6)
    ]
    base = _report()
    report = Report(base.split, records, base.stamp)
    intervals = token_intervals(report)
    boot = stratified_bootstrap(report.cells(), salt=1)
    door_train = [
        t for t in split.train if split.kinds[t] == "train" and dict(report.split["tokens"][t])["object"] == "door"
    ]
    expected = percentile_ci(np.mean([boot[t].mean(axis=1) for t in door_train], axis=0))
    assert intervals[("object", "door", "train")] == pytest.approx(expected)
    lo, hi = intervals[("object", "door", "train")]
    assert lo < report.per_token()["object"]["door"]["train_success"] < hi


def test_videos_are_linked_from_the_page_s_folder(tmp_path):
    from compenv.eval.report_html import write_report_html

    report = _report()
    report.videos = {"door-open": ["videos/door-open-0.mp4"]}  # as compenv eval --video lists them
    (tmp_path / "eval").mkdir()
    page = write_report_html(report, tmp_path / "out" / "report.html", source_dir=tmp_path / "eval")
    assert 'href="../eval/videos/door-open-0.mp4"' in page.read_text()
    beside = write_report_html(report, tmp_path / "eval" / "report.html", source_dir=tmp_path / "eval")
    assert 'href="videos/door-open-0.mp4"' in beside.read_text()


def test_html_curves_need_html_and_unknown_runs_are_named(tmp_path, capsys):
    report = _report()
    report.to_json(tmp_path / "r.json")
    assert main(["report", str(tmp_path / "r.json"), "--out", str(tmp_path / "a"), "--learning", "x"]) == 2
    assert "--html" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["report", str(tmp_path / "r.json"), "--out", str(tmp_path / "b"), "--html", "--learning", str(tmp_path)])
    assert "has no evaluation reports" in capsys.readouterr().err
    assert not (tmp_path / "b" / "report.json").exists(), "a bad --learning must fail before anything is written"


def test_learning_and_adaptation_curves_are_drawn(tmp_path):
    from compenv.eval.adaptation import AdaptationReport, curve_point
    from compenv.eval.report_html import learning_curve_points, report_html

    run = tmp_path / "run"
    (run / "evals").mkdir(parents=True)
    for step in (100, 200):
        _report().to_json(run / "evals" / f"step{step:09d}-train.json")
    points = learning_curve_points(run)
    assert [p[:2] for p in points["train"]] == [(100, pytest.approx(2 / 3)), (200, pytest.approx(2 / 3))]
    base = _report()
    records = [e for e in base.episodes if e.task == "door-open"]
    adaptation = AdaptationReport(
        {"name": "wm3c", "kinds": base.split["kinds"]},
        [0, 10],
        {"door-open": [curve_point(0, records), curve_point(10, records)]},
        True,
    )
    text = report_html(base, adaptation=adaptation, learning={"run": points})
    assert 'id="learning"' in text and 'id="adaptation"' in text
    assert "run train\nenv steps 200: 0.667" in text
    assert "door-open (recombination)\nadaptation steps 10: 0.000 [0.000, 0.561]" in text
