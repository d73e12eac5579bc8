"""Known answers for the statistics a report prints, against independent computations.

The statistics of ``compenv.eval.stats`` as a report applies them: per-task Wilson intervals
for a success rate of one run (``wilson_interval``), else percentile bootstraps
(``stratified_bootstrap``, ``bootstrap_means`` + ``percentile_ci``: runs resampled within each task,
then episodes within each run); group means and IQMs whose CIs resample every task of the group
independently; the compositional gap per test kind. Intervals are compared with
``scipy.stats.bootstrap`` (percentile method; several samples resampled independently) or
published Wilson values, point values with numbers worked out by hand or by
``scipy.stats.trim_mean``. When the report's statistics change, this file is the one to update.
"""

from __future__ import annotations

import numpy as np
import pytest
from project_paths import DATA
from scipy import stats

from compenv.eval.adaptation import AdaptationReport
from compenv.eval.report import EpisodeRecord, Report
from compenv.eval.stats import N_BOOTSTRAP, interquartile_mean, stratified_bootstrap, wilson_interval
from compenv.eval.stats import bootstrap_means as _bootstrap_task_rates
from compenv.eval.stats import percentile_ci as _ci


def _scipy_ci(samples, statistic, seed=0):
    res = stats.bootstrap(
        tuple(np.asarray(s, dtype=float) for s in samples),
        statistic,
        n_resamples=20_000,
        confidence_level=0.95,
        method="percentile",
        vectorized=True,
        rng=np.random.default_rng(seed),
    )
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


def _mean_of_means(*samples, axis=-1):
    return np.mean([s.mean(axis=axis) for s in samples], axis=0)


def _iqm_of_means(*samples, axis=-1):
    return stats.trim_mean(np.stack([s.mean(axis=axis) for s in samples]), 0.25, axis=0)


def _successes(k: int, n: int = 20) -> np.ndarray:
    return np.array([1.0] * k + [0.0] * (n - k))


def _records(task: str, successes, returns=None, seed: int = 0):
    returns = returns if returns is not None else [10.0 * s for s in successes]
    return [
        EpisodeRecord(task, i, seed, 1000 + i, bool(s), float(r), 250, 7 if s else None)
        for i, (s, r) in enumerate(zip(successes, returns, strict=True))
    ]


def _report(rates: dict[str, tuple[str, int]], n: int = 20) -> Report:
    """A report of ``n`` episodes per task; ``rates[task] = (kind, successes)``."""
    episodes = [e for task, (_, k) in rates.items() for e in _records(task, _successes(k, n))]
    split = {
        "name": "stats",
        "digest": "0" * 16,
        "kinds": {t: kind for t, (kind, _) in rates.items()},
        "tokens": {t: {"verb": t.split("-")[0], "object": t.split("-")[-1]} for t in rates},
    }
    return Report(split=split, episodes=episodes)


# ----------------------------------------------------------------------------- one task
def test_task_bootstrap_resamples_every_episode_n_bootstrap_times():
    s = _successes(10)
    boot = _bootstrap_task_rates({"a": s}, salt=0)["a"]
    assert boot.shape == (N_BOOTSTRAP,) and N_BOOTSTRAP >= 1000
    # a resample of all 20 episodes: mean 0.5, standard error sqrt(0.25 / 20) = 0.112
    assert boot.mean() == pytest.approx(0.5, abs=0.01)
    assert boot.std() == pytest.approx(np.sqrt(0.25 / 20), rel=0.08)
    assert np.all(np.isin(np.round(boot * 20), np.arange(21)))  # k / 20, a resample of 20


def test_task_ci_matches_scipy_percentile_bootstrap():
    s = _successes(10)
    lo, hi = _ci(_bootstrap_task_rates({"a": s}, salt=0)["a"])
    want_lo, want_hi = _scipy_ci([s], lambda x, axis=-1: x.mean(axis=axis))
    assert (want_lo, want_hi) == pytest.approx((0.3, 0.7), abs=0.051)  # the normal approximation: 0.5 -+ 0.22
    assert lo == pytest.approx(want_lo, abs=0.051) and hi == pytest.approx(want_hi, abs=0.051)


def test_ci_is_the_central_95_percent_of_the_resamples():
    samples = np.arange(1001, dtype=float)  # percentiles are the values themselves
    assert _ci(samples) == pytest.approx((25.0, 975.0))
    assert _ci(np.array([np.nan, 1.0, np.inf, 1.0])) == (1.0, 1.0)  # non-finite resamples left out
    lo, hi = _ci(np.array([np.nan]))
    assert np.isnan(lo) and np.isnan(hi)


def test_degenerate_tasks_have_point_intervals():
    boot = _bootstrap_task_rates({"all": np.ones(5), "none": np.zeros(5), "one": np.ones(1)}, salt=0)
    assert _ci(boot["all"]) == (1.0, 1.0) and _ci(boot["none"]) == (0.0, 0.0) and _ci(boot["one"]) == (1.0, 1.0)


def test_each_task_has_its_own_generator():
    s = _successes(7)
    alone = _bootstrap_task_rates({"a": s}, salt=0)["a"]
    both = _bootstrap_task_rates({"b": _successes(3), "a": s}, salt=0)
    np.testing.assert_array_equal(both["a"], alone)  # the other task does not change it
    assert not np.array_equal(_bootstrap_task_rates({"b": s}, salt=0)["b"], alone)  # another name, other draws
    assert not np.array_equal(_bootstrap_task_rates({"a": s}, salt=1)["a"], alone)


# ----------------------------------------------------------------------------- the report's tables
def test_per_task_values_by_hand():
    successes = [1, 0, 1, 1, 0]
    returns = [5.0, 1.0, 3.0, 4.0, 2.0]
    report = Report(
        split={"name": "s", "digest": "d", "kinds": {"a": "train"}, "tokens": {"a": {"verb": "open"}}},
        episodes=_records("a", successes, returns),
    )
    row = report.per_task()["a"]
    assert row["success"] == pytest.approx(0.6) and row["score"] == pytest.approx(0.6)
    assert row["mean_return"] == pytest.approx(3.0)
    assert row["episodes"] == 5 and row["mean_steps_to_success"] == pytest.approx(7.0)
    assert row["kind"] == "train"
    lo, hi = row["ci"]
    assert 0.0 <= lo < 0.6 < hi <= 1.0


def test_wilson_interval_known_values():
    # published 95% Wilson score intervals
    assert wilson_interval(10, 20) == pytest.approx((0.2993, 0.7007), abs=1e-4)
    assert wilson_interval(0, 10) == pytest.approx((0.0, 0.2775), abs=1e-4)
    assert wilson_interval(10, 10) == pytest.approx((0.7225, 1.0), abs=1e-4)
    assert wilson_interval(1, 4) == pytest.approx((0.0456, 0.6994), abs=1e-4)
    assert wilson_interval(1, 1) == pytest.approx((0.2065, 1.0), abs=1e-4)  # one episode still has an interval
    assert wilson_interval(0, 1) == pytest.approx((0.0, 0.7935), abs=1e-4)
    lo, hi = wilson_interval(0, 0)
    assert np.isnan(lo) and np.isnan(hi)


def test_wilson_interval_holds_the_observed_rate_exactly_at_0_and_n():
    """0/n and n/n lie inside their intervals: the bounds are exactly 0 and 1 there (the formula alone
    gives 5.6e-17 for 0 of 3 and 0.9999999999999999 for 10 of 10)."""
    for n in range(1, 41):
        for k in range(n + 1):
            lo, hi = wilson_interval(k, n)
            assert 0.0 <= lo <= k / n <= hi <= 1.0, (k, n, lo, hi)
        assert wilson_interval(0, n)[0] == 0.0 and wilson_interval(n, n)[1] == 1.0


def test_per_task_ci_of_one_run_is_wilsons():
    report = _report({"door-open": ("train", 10), "door-close": ("train", 16)})
    rows = report.per_task()
    for task, k in (("door-open", 10), ("door-close", 16)):
        assert rows[task]["ci"] == pytest.approx(wilson_interval(k, 20)) and rows[task]["ci_method"] == "wilson"


def test_per_task_ci_of_returns_matches_scipy():
    returns = [0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 20.0]
    episodes = [EpisodeRecord("a", i, 0, i, None, r, 10, None) for i, r in enumerate(returns)]
    report = Report(
        split={"name": "s", "digest": "d", "kinds": {"a": "train"}, "tokens": {"a": {"verb": "open"}}},
        episodes=episodes,
    )
    row = report.per_task()["a"]
    assert row["ci_method"] == "bootstrap" and row["score"] == pytest.approx(5.6)
    want = _scipy_ci([returns], lambda x, axis=-1: x.mean(axis=axis))
    assert row["ci"] == pytest.approx(want, abs=0.3)  # 2,000 resamples of a skewed sample: the tail moves


def test_stratified_bootstrap_resamples_runs_then_episodes():
    """Two runs, one always succeeding and one never: drawing 2 runs with replacement gives a task mean
    of 1, 0.5 or 0 with probabilities 1/4, 1/2, 1/4 (the episodes add nothing: each run is constant)."""
    boot = stratified_bootstrap({"a": {"r1": np.ones(10), "r2": np.zeros(10)}}, salt=0)["a"]
    assert boot.shape == (N_BOOTSTRAP, 2)
    means = boot.mean(axis=1)
    for value, p in ((1.0, 0.25), (0.5, 0.5), (0.0, 0.25)):
        assert np.mean(means == value) == pytest.approx(p, abs=0.04)
    assert _ci(means) == (0.0, 1.0)
    # within one run, the episodes are resampled: a run of 10 episodes half solved varies
    one = stratified_bootstrap({"a": {"r": _successes(5, 10)}}, salt=0)["a"]
    assert one.shape == (N_BOOTSTRAP, 1) and one.std() == pytest.approx(np.sqrt(0.25 / 10), rel=0.1)


def test_several_runs_give_a_run_level_interval():
    episodes = [
        EpisodeRecord("a", i, 0, i, bool(s), 0.0, 10, None, run=run)
        for run, k in (("r1", 10), ("r2", 0), ("r3", 5))
        for i, s in enumerate(_successes(k, 10))
    ]
    report = Report(
        split={"name": "s", "digest": "d", "kinds": {"a": "train"}, "tokens": {"a": {"verb": "open"}}},
        episodes=episodes,
    )
    row = report.per_task()["a"]
    assert row["runs"] == 3 and row["ci_method"] == "bootstrap-runs"
    assert row["score"] == pytest.approx(0.5)  # the mean of the runs' means: 1, 0, 0.5
    lo, hi = row["ci"]
    assert lo < 0.2 and hi > 0.8  # the runs disagree: the interval spans most of [0, 1]


RATES = {
    "reach-a": ("train", 20),
    "push-b": ("train", 16),
    "pick-c": ("train", 12),
    "open-d": ("train", 8),
    "close-e": ("train", 18),
    "press-f": ("recombination", 6),
    "slide-g": ("recombination", 10),
    "turn-h": ("novel", 2),
}


def test_group_means_iqms_and_gap_by_hand():
    agg = _report(RATES).aggregates()
    train = [1.0, 0.8, 0.6, 0.4, 0.9]
    assert agg["train"]["tasks"] == 5
    assert agg["train"]["mean"] == pytest.approx(np.mean(train))
    assert agg["train"]["iqm"] == pytest.approx(stats.trim_mean(train, 0.25))  # (0.6 + 0.8 + 0.9) / 3
    assert agg["train"]["iqm"] == pytest.approx((0.6 + 0.8 + 0.9) / 3)
    assert agg["recombination"]["mean"] == pytest.approx(0.4) and agg["novel"]["mean"] == pytest.approx(0.1)
    assert agg["test"]["tasks"] == 3 and agg["test"]["mean"] == pytest.approx((0.3 + 0.5 + 0.1) / 3)
    assert agg["test"]["iqm"] == pytest.approx(0.3)  # under 4 values: the mean
    gap = agg["gap"]
    assert set(gap) == {"recombination", "novel", "test"}
    assert gap["test"]["ratio"] == pytest.approx(0.3 / 0.74)
    assert gap["test"]["difference"] == pytest.approx(0.3 - 0.74)
    assert gap["recombination"]["difference"] == pytest.approx(0.4 - 0.74)
    assert gap["novel"]["ratio"] == pytest.approx(0.1 / 0.74)
    assert gap["test"]["ratio_undefined_fraction"] == 0.0


def test_group_cis_match_scipys_stratified_bootstrap():
    agg = _report(RATES).aggregates()
    train = [_successes(k) for t, (kind, k) in RATES.items() if kind == "train"]
    test = [_successes(k) for t, (kind, k) in RATES.items() if kind != "train"]
    assert agg["train"]["mean_ci"] == pytest.approx(_scipy_ci(train, _mean_of_means), abs=0.02)
    assert agg["test"]["mean_ci"] == pytest.approx(_scipy_ci(test, _mean_of_means), abs=0.02)
    assert agg["train"]["iqm_ci"] == pytest.approx(_scipy_ci(train, _iqm_of_means), abs=0.03)

    def difference(*samples, axis=-1):
        return _mean_of_means(*samples[5:], axis=axis) - _mean_of_means(*samples[:5], axis=axis)

    both = [*train, *test]
    ratio_ci = _scipy_ci(
        both, lambda *s, axis=-1: _mean_of_means(*s[5:], axis=axis) / _mean_of_means(*s[:5], axis=axis)
    )
    assert agg["gap"]["test"]["ratio_ci"] == pytest.approx(ratio_ci, abs=0.04)
    assert agg["gap"]["test"]["difference_ci"] == pytest.approx(_scipy_ci(both, difference), abs=0.02)


def test_interquartile_mean_by_hand():
    assert interquartile_mean([3.0, 1.0, 2.0]) == pytest.approx(2.0)  # under 4 values: the mean
    assert interquartile_mean([8, 1, 7, 2, 6, 3, 5, 4]) == pytest.approx(4.5)  # middle four: 3, 4, 5, 6
    assert interquartile_mean([0, 0, 0, 10]) == pytest.approx(0.0)  # middle two of four
    assert interquartile_mean(list(range(10))) == pytest.approx(stats.trim_mean(range(10), 0.25))
    assert np.isnan(interquartile_mean([]))


def test_area_under_the_adaptation_curve_by_hand():
    rows = [{"budget": 0, "success": 0.0}, {"budget": 100, "success": 0.5}, {"budget": 300, "success": 1.0}]
    # trapezoids: 100 * 0.25 + 200 * 0.75 = 175, over the range 300
    assert AdaptationReport.area_under_curve(rows) == pytest.approx(175 / 300)
    assert AdaptationReport.area_under_curve([{"budget": 0, "success": 0.4}]) == pytest.approx(0.4)
    # budgets need not start at 0: the area is over their range
    late = [{"budget": 100, "success": 0.2}, {"budget": 200, "success": 0.4}, {"budget": 300, "success": 1.0}]
    assert AdaptationReport.area_under_curve(late) == pytest.approx((100 * 0.3 + 100 * 0.7) / 200)
    # a range of zero width: the mean score
    same = [{"budget": 50, "success": 0.2}, {"budget": 50, "success": 0.6}]
    assert AdaptationReport.area_under_curve(same) == pytest.approx(0.4)
    assert AdaptationReport.area_under_curve([{"budget": 0, "score": 3.0}, {"budget": 10, "score": 5.0}]) == 4.0


def test_a_task_never_solved_has_no_steps_to_success():
    report = Report(
        split={"name": "s", "digest": "d", "kinds": {"a": "train"}, "tokens": {"a": {"verb": "open"}}},
        episodes=_records("a", [0, 0, 0]),
    )
    row = report.per_task()["a"]
    assert row["success"] == 0.0 and row["mean_steps_to_success"] is None
    assert row["ci"] == pytest.approx(wilson_interval(0, 3))


def test_return_scored_tasks_have_no_success_rate():
    """Episodes without a success signal (CompSynth) are scored by their mean return."""
    episodes = [EpisodeRecord("a", i, 0, i, None, float(r), 10, None) for i, r in enumerate([1.0, 2.0, 6.0])]
    report = Report(
        split={"name": "s", "digest": "d", "kinds": {"a": "train"}, "tokens": {"a": {"verb": "open"}}},
        episodes=episodes,
    )
    row = report.per_task()["a"]
    assert report.metric == "return"
    assert row["success"] is None and row["score"] == pytest.approx(3.0) and row["mean_return"] == pytest.approx(3.0)


# ----------------------------------------------------------------------------- edge cases
def test_interquartile_mean_of_one_value_and_along_an_axis():
    assert interquartile_mean([0.7]) == 0.7
    assert type(interquartile_mean([0.7, 0.1, 0.4, 0.2])) is float  # a plain float for the JSON report
    m = np.array([[8, 1, 7, 2, 6, 3, 5, 4], [0, 0, 0, 10, 0, 0, 0, 0]], dtype=float)
    np.testing.assert_allclose(interquartile_mean(m, axis=1), [4.5, 0.0])  # each row's middle four
    np.testing.assert_allclose(interquartile_mean(m.T, axis=0), [4.5, 0.0])


def test_ci_of_a_single_finite_resample_is_that_value():
    assert _ci(np.array([0.3])) == (0.3, 0.3)
    assert _ci(np.array([np.nan, 0.3, -np.inf])) == (0.3, 0.3)


def test_stratified_bootstrap_resamples_every_episode_of_each_drawn_run():
    """Two identical runs, 5 of 10 episodes solved (the first five): each drawn run's mean is a
    resample of all 10 episodes, so the task mean has mean 0.5 and standard deviation
    sqrt(0.25 / 10 / 2) = 0.079 (a resample that skipped the first episode would centre on 4/9)."""
    s = _successes(5, 10)
    boot = stratified_bootstrap({"a": {"r1": s, "r2": s.copy()}}, salt=0)["a"]
    assert boot.shape == (N_BOOTSTRAP, 2)
    assert np.all(np.isin(np.round(boot * 10), np.arange(11)))  # k / 10: a resample of 10 episodes
    means = boot.mean(axis=1)
    assert means.mean() == pytest.approx(0.5, abs=0.01)
    assert means.std() == pytest.approx(np.sqrt(0.25 / 10 / 2), rel=0.1)


def test_two_runs_of_a_task_give_a_run_level_bootstrap():
    episodes = [
        EpisodeRecord("a", i, 0, i, bool(s), 0.0, 10, None, run=run)
        for run, k in (("r1", 10), ("r2", 4))
        for i, s in enumerate(_successes(k, 10))
    ]
    report = Report(
        split={"name": "s", "digest": "d", "kinds": {"a": "train"}, "tokens": {"a": {"verb": "open"}}},
        episodes=episodes,
    )
    row = report.per_task()["a"]
    assert row["runs"] == 2 and row["ci_method"] == "bootstrap-runs" and row["score"] == pytest.approx(0.7)
    lo, hi = row["ci"]
    assert lo < 0.45 and hi == 1.0  # both runs drawn as r2 (mean about 0.4) a quarter of the time; both r1: 1.0


def test_gap_leaves_out_a_missing_kind_and_has_no_ratio_when_train_is_never_solved():
    agg = _report({"reach-a": ("train", 10), "push-b": ("train", 6), "turn-h": ("novel", 4)}).aggregates()
    assert set(agg["gap"]) == {"novel", "test"}  # no recombination task: that row only is left out
    assert agg["gap"]["test"]["difference"] == pytest.approx(0.2 - 0.4)
    assert agg["gap"]["novel"]["ratio"] == pytest.approx(0.5)

    zero = _report({"reach-a": ("train", 0), "push-b": ("train", 0), "press-f": ("recombination", 5)}).aggregates()
    row = zero["gap"]["recombination"]
    assert row["difference"] == pytest.approx(0.25)
    assert row["ratio"] is None and row["ratio_undefined_fraction"] == 1.0  # every resample's train mean is 0
    assert np.isnan(row["ratio_ci"][0]) and np.isnan(row["ratio_ci"][1])


def test_gap_of_returns_has_a_difference_and_no_ratio():
    episodes = [
        EpisodeRecord(task, i, 0, i, None, float(r), 10, None)
        for task, returns in (("a", [1.0, 3.0]), ("b", [5.0, 7.0]))
        for i, r in enumerate(returns)
    ]
    report = Report(
        split={
            "name": "s",
            "digest": "d",
            "kinds": {"a": "train", "b": "novel"},
            "tokens": {"a": {"verb": "open"}, "b": {"verb": "close"}},
        },
        episodes=episodes,
    )
    assert report.metric == "return"
    row = report.aggregates()["gap"]["novel"]
    assert row["difference"] == pytest.approx(4.0)
    assert row["ratio"] is None and row["ratio_undefined_fraction"] == 1.0  # a return's sign is arbitrary
    assert np.isnan(row["ratio_ci"][0]) and np.isnan(row["ratio_ci"][1])


def _report_numbers_variants():
    """The report of ``tests/data/report-numbers/input.json`` (27 tasks, 2 runs) as three variants:
    both runs (bootstrap over runs), one run (Wilson intervals), scored by return (bootstrap over episodes)."""
    import dataclasses
    import json

    data = json.loads((DATA / "report-numbers" / "input.json").read_text())
    report = Report.from_dict(data)
    one = Report(report.split, [e for e in report.episodes if e.run == "run0"], report.stamp)
    scored_by_return = [dataclasses.replace(e, success=None, first_success_step=None) for e in report.episodes]
    return {"runs": report, "one-run": one, "return": Report(report.split, scored_by_return, report.stamp)}


def test_written_report_numbers_are_those_of_the_code_before_the_summaries_were_kept():
    """Summary, markdown, table and half-widths equal, to the last digit, what the report wrote before it
    computed each summary once (``expected.json``, written by that code from the same input)."""
    import json

    from compenv.eval.plots import markdown

    expected = json.loads((DATA / "report-numbers" / "expected.json").read_text())
    for name, report in _report_numbers_variants().items():
        d = report.to_dict()
        got = {
            "summary": d["summary"],
            "metric": d["metric"],
            "markdown": markdown(report, {"tasks": "tasks.png"}),
            "table": report.table(),
            "halfwidths": report.halfwidths(0.05),
        }
        got = json.loads(json.dumps(got))
        for key, value in got.items():
            assert value == expected[name][key], (name, key)


def test_write_report_bootstraps_each_summary_once(tmp_path, monkeypatch):
    """Writing a report (markdown, JSON, three plots) runs the per-task and the group bootstrap once each."""
    from compenv.eval import plots, summary

    calls = []

    def counted(cells, salt):
        calls.append(salt)
        return stratified_bootstrap(cells, salt)

    monkeypatch.setattr(summary, "stratified_bootstrap", counted)
    report = _report_numbers_variants()["runs"]
    plots.write_report(report, tmp_path)
    assert sorted(calls) == [0, 1]
    report.per_task(), report.aggregates(), report.table()
    assert sorted(calls) == [0, 1]  # kept
    report.episodes.pop()
    report.per_task()
    assert sorted(calls) == [0, 0, 1]  # the records changed: computed again
