"""Statistics of reports across training runs (rliable's): run-level CIs, IQM, Wilson intervals, pairing."""

from __future__ import annotations

import math

import numpy as np
import pytest

import compenv
from compenv.eval.report import EpisodeRecord, Report, ReportError
from compenv.eval.stats import interquartile_mean, wilson_interval


def _report(scores: dict[str, dict[str | None, list[float]]], kinds: dict[str, str], agent="a") -> Report:
    """A success-scored report: ``scores[task][run]`` are the run's episode successes (0/1)."""
    records = [
        EpisodeRecord(task, i, 0, i, bool(s), float(s), 10, 1 if s else None, run=run)
        for task, runs in scores.items()
        for run, successes in runs.items()
        for i, s in enumerate(successes)
    ]
    tokens = {t: {"verb": t.split("-")[1], "object": t.split("-")[0]} for t in kinds}
    split = {"name": "s", "digest": "d", "family": "metaworld", "kinds": kinds, "tokens": tokens}
    return Report(split, records, {"agent": agent, "env_kwargs": {}})


def test_three_runs_get_a_run_level_ci():
    """Runs at 10/10, 0/10, 0/10 are one success in three runs, not 10 in 30 episodes."""
    kinds = {"door-open": "train"}
    runs = _report({"door-open": {"r1": [1] * 10, "r2": [0] * 10, "r3": [0] * 10}}, kinds)
    row = runs.per_task()["door-open"]
    assert row["score"] == pytest.approx(1 / 3) and row["runs"] == 3 and row["ci_method"] == "bootstrap-runs"
    assert row["ci"] == (0.0, 1.0)  # resampling 3 runs: 0, 1, 2 or 3 of them at 10/10
    assert runs.aggregates()["train"]["mean_ci"] == (0.0, 1.0)
    # pooled as 30 episodes of one run, the interval is far narrower
    pooled = _report({"door-open": {None: [1] * 10 + [0] * 20}}, kinds)
    lo, hi = pooled.per_task()["door-open"]["ci"]
    assert 0.15 < lo < 0.2 and 0.5 < hi < 0.55
    assert "stratified bootstrap over runs, then episodes" in runs.table()


def test_iqm_is_rliables_on_random_matrices():
    metrics = pytest.importorskip("rliable.metrics")
    rng = np.random.default_rng(0)
    for shape in [(3, 5), (5, 2), (10, 7), (1, 3), (4, 1), (7, 13)]:
        matrix = rng.random(shape)
        assert interquartile_mean(matrix) == pytest.approx(metrics.aggregate_iqm(matrix), abs=1e-12)
    # the report's IQM is over the runs x tasks matrix of per-run task scores (not over task means)
    successes = rng.random((5, 4)) < rng.random(4)  # 5 runs x 4 tasks, 8 episodes each, per-task rates
    tasks = ["door-open", "door-close", "drawer-open", "drawer-close"]
    scores = {
        t: {f"run{r}": list((rng.random(8) < successes[r, j] * 0.8 + 0.1).astype(int)) for r in range(5)}
        for j, t in enumerate(tasks)
    }
    report = _report(scores, {t: "train" for t in tasks})
    matrix = np.stack([report.score_matrix()[t] for t in tasks], axis=1)  # (runs, tasks)
    assert matrix.shape == (5, 4)
    assert report.aggregates()["train"]["iqm"] == pytest.approx(metrics.aggregate_iqm(matrix), abs=1e-12)
    assert report.aggregates()["train"]["mean"] == pytest.approx(matrix.mean())
    # and its CI is close to rliable's own stratified bootstrap of the same matrix (other generators)
    from rliable import library as rly

    _, cis = rly.get_interval_estimates({"a": matrix}, lambda x: np.array([metrics.aggregate_iqm(x)]), reps=2000)
    lo, hi = report.aggregates()["train"]["iqm_ci"]
    assert abs(lo - cis["a"][0, 0]) < 0.1 and abs(hi - cis["a"][1, 0]) < 0.1


def test_wilson_intervals_are_never_points():
    lo, hi = wilson_interval(0, 10)
    assert lo == 0.0 and hi == pytest.approx(Z2 / (10 + Z2))  # 0.2775
    lo, hi = wilson_interval(10, 10)
    assert lo == pytest.approx(10 / (10 + Z2)) and hi == 1.0
    assert wilson_interval(5, 10) == pytest.approx((0.2366, 0.7634), abs=1e-4)
    report = _report(
        {"door-open": {None: [1] * 10}, "door-close": {None: [0] * 10}}, {"door-open": "train", "door-close": "train"}
    )
    rows = report.per_task()
    assert rows["door-open"]["ci"][0] == pytest.approx(0.7225, abs=1e-4) and rows["door-open"]["ci"][1] == 1.0
    assert rows["door-close"]["ci"] == (0.0, pytest.approx(0.2775, abs=1e-4))
    assert "Wilson score interval" in report.table()
    assert math.isnan(wilson_interval(0, 0)[0])


Z2 = 1.959963984540054**2


def test_runs_evaluated_on_the_same_episodes_merge():
    def run(name):
        return compenv.evaluate("random", "synthetic", tasks=["synth-012"], episodes=2, run=name, progress=False)

    a, b = run("a"), run("b")
    assert [e.reset_seed for e in a.episodes] == [e.reset_seed for e in b.episodes]  # the same episodes
    merged = Report.merge([a, b])
    assert merged.runs == ["a", "b"] and merged.stamp["runs"] == ["a", "b"] and len(merged.episodes) == 4
    assert merged.per_task()["synth-012"]["runs"] == 2
    with pytest.raises(ReportError, match="of run 'a' appears twice"):
        Report.merge([a, a])
    unnamed = compenv.evaluate("random", "synthetic", tasks=["synth-012"], episodes=2, progress=False)
    with pytest.raises(ReportError, match=r"unnamed run appears twice; .*run=ID"):
        Report.merge([unnamed, unnamed])
    # an agent can carry its run id
    agent = compenv.RandomAgent(seed=0)
    agent.run_id = "seed3"
    assert {
        e.run for e in compenv.evaluate(agent, "synthetic", tasks=["synth-012"], episodes=1, progress=False).episodes
    } == {"seed3"}


def test_privileged_and_unprivileged_reports_do_not_merge():
    kinds = {"door-open": "train"}
    a, b = _report({"door-open": {"a": [1]}}, kinds), _report({"door-open": {"b": [1]}}, kinds)
    b.stamp["privileged"] = True
    with pytest.raises(ReportError, match="cannot merge privileged results"):
        Report.merge([a, b])


def test_gap_per_kind_and_halfwidth_hint():
    kinds = {"door-open": "train", "door-close": "recombination", "lid-close": "novel"}
    r = _report(
        {
            "door-open": {None: [1] * 8 + [0] * 2},
            "door-close": {None: [1] * 4 + [0] * 6},
            "lid-close": {None: [0] * 10},
        },
        kinds,
    )
    gap = r.aggregates()["gap"]
    assert gap["recombination"]["difference"] == pytest.approx(-0.4) and gap["recombination"]["ratio"] == 0.5
    assert gap["novel"]["ratio"] == 0.0 and gap["test"]["ratio"] == pytest.approx(0.25)
    hint = r.halfwidths(target=0.05)
    half = hint["door-open"]["halfwidth"]
    assert half == pytest.approx((r.per_task()["door-open"]["ci"][1] - r.per_task()["door-open"]["ci"][0]) / 2)
    assert hint["door-open"]["needed"] == {"episodes_per_run": math.ceil(10 * (half / 0.05) ** 2)}
    assert "group:test" in hint


def test_report_cli_prints_halfwidths_and_the_episodes_to_reach_a_target(tmp_path, capsys):
    from compenv.cli import main

    kinds = {"door-open": "train", "door-close": "recombination"}
    r = _report({"door-open": {None: [1, 0] * 5}, "door-close": {None: [1] * 3 + [0] * 7}}, kinds)
    path = r.to_json(tmp_path / "r.json")
    assert main(["report", str(path), "--out", str(tmp_path / "out"), "--target-halfwidth", "0.1"]) == 0
    text = capsys.readouterr().out
    half = r.halfwidths(0.1)["door-open"]
    assert "CI half-widths (target 0.1):" in text and "door-open (widest task)" in text
    assert f"about {half['needed']['episodes_per_run']} episodes per task and run" in text
    assert half["needed"]["episodes_per_run"] == math.ceil(10 * (half["halfwidth"] / 0.1) ** 2) > 50


def test_probability_of_improvement_and_profiles_known_answers():
    from compenv.eval.compare import compare, performance_profile

    kinds = {"door-open": "train", "door-close": "recombination"}
    x = _report({"door-open": {None: [1, 1, 0, 0]}, "door-close": {None: [1, 1, 1, 1]}}, kinds, agent="x")
    y = _report({"door-open": {None: [0, 1, 0, 1]}, "door-close": {None: [0, 0, 0, 0]}}, kinds, agent="y")
    result = compare(x, y)
    assert result["units"] == "paired episodes"
    # door-open, episode by episode: 1>0, 1=1, 0=0, 0<1 -> (1 + .5 + .5 + 0) / 4; door-close: always better
    assert result["per_task"]["door-open"]["probability_of_improvement"] == 0.5
    assert result["per_task"]["door-close"]["probability_of_improvement"] == 1.0
    assert result["probability_of_improvement"] == 0.75
    lo, hi = result["probability_of_improvement_ci"]
    assert lo < 0.75 < hi <= 1.0
    assert result["per_task"]["door-close"]["difference"] == 1.0
    # runs: rliable's Mann-Whitney over runs (0.2 < 0.5, 0.8 > 0.5)
    xr = _report({"door-open": {"a": [1, 0, 0, 0, 0], "b": [1, 1, 1, 1, 0]}}, {"door-open": "train"}, agent="x")
    yr = _report({"door-open": {"c": [1, 0, 1, 0]}}, {"door-open": "train"}, agent="y")
    assert compare(xr, yr)["per_task"]["door-open"]["probability_of_improvement"] == 0.5
    assert compare(xr, yr)["units"] == "runs"
    # profile: the fraction of run x task scores above tau, each task weighing the same
    prof = performance_profile(xr, np.array([0.1, 0.5, 0.9]))
    assert prof["fraction_above"] == [1.0, 0.5, 0.0]
    assert all(lo <= v <= hi for v, lo, hi in zip(prof["fraction_above"], prof["ci_low"], prof["ci_high"], strict=True))


def test_report_cli_compares_two_agents(tmp_path, capsys):
    from compenv.cli import main

    def run(agent):
        report = compenv.evaluate(
            agent, "synthetic", "all", tasks=["synth-012", "synth-111"], episodes=3, progress=False
        )
        return str(report.to_json(tmp_path / f"{agent}.json"))

    planner, random = run("planner"), run("random")
    assert main(["report", planner, random, "--out", str(tmp_path / "cmp")]) == 0
    text = capsys.readouterr().out
    assert "X = planner(horizon=4), Y = random (paired episodes): P(X > Y) = " in text
    md = (tmp_path / "cmp" / "comparison.md").read_text()
    assert "probability of improvement" in md and "| synth-012 | recombination |" in md
    assert (tmp_path / "cmp" / "profiles.png").read_bytes()[:4] == b"\x89PNG"


def test_the_spread_over_seeds_is_the_sample_std_everywhere():
    """One convention for "+- std over seeds" (``compenv.eval.stats.spread``): the sample std (ddof=1)."""
    from compenv.eval.stats import spread, std_over_seeds

    assert std_over_seeds([1.0, 2.0, 3.0]) == pytest.approx(1.0)  # the population std would be 0.816
    assert std_over_seeds([4.0]) == 0.0
    row = spread([1.0, None, 2.0, float("nan"), 3.0])
    assert row == {"mean": 2.0, "std": pytest.approx(1.0), "seeds": 3, "values": [1.0, 2.0, 3.0]}
    assert spread([None])["mean"] is None


def test_a_comparison_of_two_settings_of_one_agent_is_titled_by_what_differs():
    from compenv.eval.compare import compare, comparison_markdown, short_names

    full = "wm3c(a=1, b=f(c, d), zero_shot=map, policy=plan(horizon=6, value=false))"
    assert short_names(full, "wm3c(a=1, b=f(c, d), zero_shot=map)") == (
        "wm3c(..., policy=plan(horizon=6, value=false))",
        "wm3c(...)",
    )
    assert short_names("wm3c(a=1, b=2)", "wm3c(a=1, b=3)") == ("wm3c(..., b=2)", "wm3c(..., b=3)")
    # a setting with commas of its own is one setting: it differs whole
    assert short_names("w(a=1, p=plan(h=6, v=f))", "w(a=1, p=plan(h=4, v=f))") == (
        "w(..., p=plan(h=6, v=f))",
        "w(..., p=plan(h=4, v=f))",
    )
    assert short_names("wm3c(k=1, f=True)", "dreamerv3(k=1, f=False)") == (
        "wm3c(..., f=True)",
        "dreamerv3(..., f=False)",
    )
    for x, y in (("planner(horizon=4)", "random"), ("a(k=1)", "a(k=2)"), ("a(k=1)", "a(k=1)")):
        assert short_names(x, y) == (x, y)  # a name without settings, nothing shared, or the same name: as given
    reports = [
        compenv.evaluate("planner", "synthetic", "test", tasks=["synth-012"], episodes=2, progress=False)
        for _ in range(2)
    ]
    reports[0].stamp["agent_name"], reports[1].stamp["agent_name"] = "p(h=4, v=1)", "p(h=4, v=2)"
    md = comparison_markdown(compare(*reports))
    assert md.startswith("# p(..., v=1) (X) vs p(..., v=2) (Y)\n")
    assert md.endswith("- X: `p(h=4, v=1)`\n- Y: `p(h=4, v=2)`\n")
