"""The report's and the runs' plots show what they draw: each figure is drawn, then its matplotlib
artists (bars, dots, legends, tick labels, titles) are checked where they land on the canvas."""

from __future__ import annotations

import json

import numpy as np
import pytest

import compenv.io
from compenv.eval.evaluation import split_info
from compenv.eval.report import EpisodeRecord, Report
from compenv.tasks.splits import load_split


@pytest.fixture
def drawn(monkeypatch):
    """The figures the plotting functions write, drawn and kept open (``write_png`` only records them)."""
    figures = []

    def keep(fig, path, dpi=110, **kwargs):
        fig.set_dpi(dpi)
        fig.canvas.draw()
        figures.append(fig)
        return path

    monkeypatch.setattr(compenv.io, "write_png", keep)
    monkeypatch.setattr("compenv.eval.plots.write_png", keep)
    monkeypatch.setattr("agents.common.plots.write_png", keep)
    yield figures
    plt = compenv.io.pyplot()
    for fig in figures:
        plt.close(fig)


def _test_only_report(successes: dict[str, int], episodes: int = 5) -> Report:
    """A report of the wm3c split's test tasks only: ``successes[task]`` of ``episodes`` (0 elsewhere)."""
    split = load_split("wm3c")
    records = [
        EpisodeRecord(task, i, 0, i, i < successes.get(task, 0), float(i < successes.get(task, 0)), 250, None)
        for task in split.test
        for i in range(episodes)
    ]
    data = split_info(split, split.tasks())
    return Report(data, records, {"agent": "test-agent"})


def _overlap(a, b) -> bool:
    """Whether two display boxes share an area (touching edges do not count)."""
    return a.x0 < b.x1 - 0.5 and b.x0 < a.x1 - 0.5 and a.y0 < b.y1 - 0.5 and b.y0 < a.y1 - 0.5


def test_task_bars_show_a_score_of_zero_and_keep_the_legend_off_the_bars(drawn, tmp_path):
    from compenv.eval.plots import task_bars

    # the last task in the drawing's order, the only one that succeeds: where the legend used to be
    report = _test_only_report({"handle-press-side": 5})
    task_bars(report, tmp_path / "tasks.png")
    (fig,) = drawn
    ax = fig.axes[0]
    renderer = fig.canvas.get_renderer()
    order = [t.get_text() for t in ax.get_xticklabels()]
    scores = report.per_task()
    # every score is marked where it is, a score of 0 too, above the bottom of the axes
    dots = [c for c in ax.collections if len(c.get_offsets()) == len(order)]
    assert dots, "no mark per task"
    points = np.asarray(dots[0].get_offsets())
    assert np.allclose(points[:, 1], [scores[t]["score"] for t in order])
    assert ax.get_ylim()[0] < 0.0, "a score of 0 would sit on the axis line"
    # the legend covers no bar and no mark
    legend = ax.get_legend().get_window_extent(renderer)
    bars = [p for p in ax.patches if p.get_height() > 0]
    assert bars
    for bar in bars:
        assert not _overlap(legend, bar.get_window_extent(renderer)), "the legend covers a bar"
    assert not _overlap(legend, ax.get_window_extent(renderer)), "the legend lies over the bars' area"
    # it names the kinds drawn, no other
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["recombination", "novel"]


def test_token_bars_keep_every_token_name_whole_and_draw_no_empty_side(drawn, tmp_path):
    from compenv.eval.plots import token_bars

    report = _test_only_report({"coffee-button": 5, "handle-press": 2})
    token_bars(report, tmp_path / "tokens.png")
    (fig,) = drawn
    renderer = fig.canvas.get_renderer()
    panels = [ax for ax in fig.axes if ax.get_xticklabels()]
    assert len(panels) == 2
    names = {t.get_text() for ax in panels for t in ax.get_xticklabels()}
    assert "press-side" in names
    figure_box = fig.get_window_extent(renderer)
    for ax in panels:
        for label in ax.get_xticklabels():
            box = label.get_window_extent(renderer)
            assert figure_box.x0 <= box.x0 and box.y0 >= figure_box.y0, f"{label.get_text()!r} leaves the figure"
            for other in panels:
                if other is not ax:
                    assert not _overlap(box, other.get_window_extent(renderer)), (
                        f"{label.get_text()!r} runs under the panel below"
                    )
    for ax in panels:
        # a test-only report: one side of bars, the test tasks', and no "-" for the missing train side
        assert [t.get_text() for t in ax.get_legend().get_texts()] == ["test"]
        assert not [t for t in ax.texts if t.get_text() == "-"]
        assert len(ax.patches) == len(ax.get_xticklabels())


def test_token_bars_of_both_sides_still_draw_both(drawn, tmp_path):
    from compenv.eval.plots import token_bars

    test = _test_only_report({"coffee-button": 5})
    split = load_split("wm3c")
    train = [EpisodeRecord(t, i, 0, i, True, 1.0, 250, 5) for t in split.train for i in range(2)]
    report = Report(test.split, test.episodes + train, test.stamp)
    token_bars(report, tmp_path / "tokens.png")
    (fig,) = drawn
    for ax in fig.axes:
        assert [t.get_text() for t in ax.get_legend().get_texts()] == ["train", "test"]


def test_a_step_logged_twice_draws_one_point_in_step_order(drawn, tmp_path):
    from agents.common import plot_curves

    rows = [
        {"step": 40, "loss": 3.0},
        {"step": 80, "loss": 2.0},
        {"step": 120, "loss": 1.5},
        {"step": 120, "loss": 1.4},
    ]
    plot_curves(rows, tmp_path / "losses.png", keys=["loss"])
    (fig,) = drawn
    (line,) = fig.axes[0].get_lines()
    steps = np.asarray(line.get_xdata())
    assert np.all(np.diff(steps) > 0), f"the curve goes back on itself: steps {steps.tolist()}"
    assert np.asarray(line.get_ydata()).tolist() == [3.0, 2.0, 1.4]  # the later row of a step counts


def test_render_grid_titles_clear_the_frames_above(drawn, monkeypatch, tmp_path):
    from compenv import gallery

    split = load_split("wm3c")
    names = [t.name for t in split.tasks()]
    # the layout does not depend on what the frames show: blank frames of the size the README uses
    monkeypatch.setattr(
        gallery, "first_frames", lambda specs, size, **kw: [np.zeros((size, size, 3), np.uint8)] * len(specs)
    )
    gallery.render_grid(names, tmp_path / "grid.png", size=96, columns=9, kinds=dict(split.kinds), progress=False)
    (fig,) = drawn
    renderer = fig.canvas.get_renderer()
    axes = np.asarray(fig.axes).reshape(3, 9)
    for row in range(1, 3):
        for col in range(9):
            title = axes[row, col].title.get_window_extent(renderer)
            frame_above = axes[row - 1, col].get_window_extent(renderer)  # the image's box (aspect applied)
            assert title.y1 <= frame_above.y0 + 0.5, (
                f"row {row + 1}, column {col + 1}: the title runs into the frame above"
            )
    assert axes[2, 0].title.get_text().startswith("faucet-close")


def test_mtsac_logs_each_step_of_a_key_once(tmp_path):
    """The run's last step was logged twice (by the callback and after learn): losses.png ended in a vertical line."""
    from agents.mtsac import cli

    out = tmp_path / "run"
    sets = ["learning_starts=40", "log_every=40", "checkpoint_every=1000", "eval_every=0", "seed=1", "obs_mode=state"]
    args = ["train", "--split", "wm3c", "--preset", "tiny", "--steps", "80", "--out", str(out)]
    assert cli.main(args + [a for s in sets for a in ("--set", s)]) == 0
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    seen: set[tuple[int, str]] = set()
    for row in rows:
        for key in row:
            if key != "step":
                assert (row["step"], key) not in seen, f"{key!r} logged twice at step {row['step']}"
                seen.add((row["step"], key))
    assert (80, "train/critic") in seen
