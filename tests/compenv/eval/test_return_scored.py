"""CompSynth in the evaluation protocol: episodes scored by return, the planner, normalized scores."""

from __future__ import annotations

import json

import numpy as np
import pytest

import compenv
from compenv.cli import main
from compenv.eval.adaptation import AdaptationReport
from compenv.eval.adapters import AgentSpecError
from compenv.eval.plots import write_report
from compenv.eval.report import Report, ReportError
from compenv.reference import PlannerAgent

SYNTH_TASKS = ["synth-000", "synth-111", "synth-012"]  # two train tasks, one recombination
EPISODES = 3


@pytest.fixture(scope="module")
def synth_reports():
    def run(agent, **kwargs):
        return compenv.evaluate(
            agent, "synthetic", phase="all", tasks=SYNTH_TASKS, episodes=EPISODES, progress=False, **kwargs
        )

    return {"random": run("random"), "planner": run("planner"), "planner1": run(PlannerAgent(horizon=1))}


def test_synthetic_episodes_are_scored_by_return_with_success_not_applicable(synth_reports):
    report = synth_reports["random"]
    assert report.tasks == SYNTH_TASKS and len(report.episodes) == len(SYNTH_TASKS) * EPISODES
    assert all(e.success is None and e.first_success_step is None and e.length == 50 for e in report.episodes)
    assert report.metric == "return" and report.stamp["scored_by"] == "return"
    row = report.per_task()["synth-012"]
    assert row["success"] is None and row["kind"] == "recombination"
    returns = [e.episode_return for e in report.episodes if e.task == "synth-012"]
    assert row["score"] == pytest.approx(np.mean(returns)) == pytest.approx(row["mean_return"])
    lo, hi = row["ci"]
    assert lo < row["score"] < hi
    agg = report.aggregates()
    assert agg["gap"]["recombination"]["ratio"] is None  # no ratio of returns
    train = np.mean([report.per_task()[t]["score"] for t in SYNTH_TASKS[:2]])
    assert agg["gap"]["recombination"]["difference"] == pytest.approx(row["score"] - train)
    table = report.table()
    assert "scored by return" in table and "success" not in table.split("(")[0].splitlines()[0]
    assert set(report.per_token()["l1"]["0"]) == {"train_return", "test_return", "train_tasks", "test_tasks"}


def test_planner_beats_random_by_a_margin_on_a_fixed_seed(synth_reports):
    random, planner = synth_reports["random"].per_task(), synth_reports["planner"].per_task()
    # the same episodes (reset seeds), so every task's difference is paired
    assert [e.reset_seed for e in synth_reports["random"].episodes] == [
        e.reset_seed for e in synth_reports["planner"].episodes
    ]
    for task in SYNTH_TASKS:  # measured: the planner is 5.8 to 13.5 return above random on each of these
        assert planner[task]["mean_return"] > random[task]["mean_return"] + 4.0
    assert synth_reports["planner"].stamp["agent"] == "planner(horizon=4)"
    assert synth_reports["planner"].stamp["privileged"] and not synth_reports["random"].stamp["privileged"]
    # a longer horizon plans no worse on these episodes, summed over tasks
    one = synth_reports["planner1"].per_task()
    assert sum(planner[t]["mean_return"] for t in SYNTH_TASKS) >= sum(one[t]["mean_return"] for t in SYNTH_TASKS)


def test_normalized_scores_are_0_for_random_and_1_for_the_planner(synth_reports):
    random, planner = synth_reports["random"], synth_reports["planner"]
    for agent, expected in ((random, 0.0), (planner, 1.0)):
        norm = agent.normalized(random, planner)
        assert norm.metric == "normalized"
        for row in norm.per_task().values():
            assert row["score"] == pytest.approx(expected, abs=1e-9)
        assert norm.aggregates()["train"]["mean"] == pytest.approx(expected, abs=1e-9)
    # an agent in between scores in between, by the known formula
    mid = synth_reports["planner1"].normalized(random, planner)
    r, p, m = random.per_task(), planner.per_task(), synth_reports["planner1"].per_task()
    for task, row in mid.per_task().items():
        want = (m[task]["mean_return"] - r[task]["mean_return"]) / (p[task]["mean_return"] - r[task]["mean_return"])
        assert row["score"] == pytest.approx(want)
        assert 0.0 < row["score"] <= 1.0 + 1e-9
    assert "normalized score" in mid.table() and mid.aggregates()["gap"]["test"]["ratio"] is not None
    with pytest.raises(ReportError, match="normalized already"):
        mid.normalized(random, planner)
    with pytest.raises(ReportError, match="same on tasks"):
        planner.normalized(random, random)
    only = compenv.evaluate("random", "synthetic", tasks=["synth-012"], episodes=1, progress=False)
    with pytest.raises(ReportError, match="no episodes of tasks"):
        random.normalized(only, planner)
    other = compenv.evaluate("random", "synthetic", episodes=1, tasks=["synth-012"], process_seed=1, progress=False)
    with pytest.raises(ReportError, match="other environment settings"):
        other.normalized(random, planner)


def test_return_scored_and_normalized_reports_round_trip_json(synth_reports, tmp_path):
    random, planner = synth_reports["random"], synth_reports["planner"]
    for report in (random, synth_reports["planner1"].normalized(random, planner)):
        back = Report.from_json(report.to_json(tmp_path / f"{report.metric}.json"))
        assert back.episodes == report.episodes and back.references == report.references
        assert back.to_dict() == report.to_dict() and back.metric == report.metric
    data = json.loads((tmp_path / "return.json").read_text())
    assert data["metric"] == "return" and data["summary"]["per_task"]["synth-000"]["success"] is None
    assert data["episodes"][0]["success"] is None
    with pytest.raises(ReportError, match="normalized by different references"):
        Report.merge([random, random.normalized(random, planner)])


def test_synthetic_report_files_and_cli_normalized_report(synth_reports, tmp_path, capsys):
    random, planner = synth_reports["random"], synth_reports["planner"]
    files = write_report(random, tmp_path / "out")
    assert "heatmap" not in files  # three language components: no two-token grid
    assert files["tasks"].read_bytes()[:4] == b"\x89PNG"
    text = files["markdown"].read_text()
    assert "scored by return" in text and "| synth-012 | recombination |" in text
    paths = {}
    for name, report in (("random", random), ("planner", planner), ("agent", synth_reports["planner1"])):
        paths[name] = str(report.to_json(tmp_path / f"{name}.json"))
    out = tmp_path / "norm"
    code = main(
        ["report", paths["agent"], "--out", str(out), "--random", paths["random"], "--planner", paths["planner"]]
    )
    assert code == 0
    printed = capsys.readouterr().out
    assert "normalized score" in printed
    md = (out / "report.md").read_text()
    assert "random reference: random" in md and "planner reference: planner(horizon=4)" in md
    assert Report.from_json(out / "report.json").metric == "normalized"
    assert main(["report", paths["agent"], "--out", str(out), "--random", paths["random"]]) == 2


def test_planner_checks_its_process_and_family():
    with pytest.raises(ValueError, match="does not emit the env's observations"):
        compenv.evaluate(PlannerAgent(process_seed=1), "synthetic", tasks=["synth-012"], episodes=1, progress=False)
    with pytest.raises(ValueError, match="family 'metaworld'"):
        PlannerAgent().reset("door-open")
    with pytest.raises(AgentSpecError, match="horizon must be a positive int"):
        compenv.evaluate("planner:x", "synthetic", episodes=1, progress=False)
    # the spec builds the planner for the evaluated envs' process, and with the given horizon
    report = compenv.evaluate("planner:2", "synthetic", tasks=["synth-012"], episodes=1, process_seed=1, progress=False)
    assert report.stamp["agent"] == "planner(horizon=2)" and report.stamp["env_kwargs"]["process_seed"] == 1
    # the planner's plan is the best first action by exhaustive search: check one step by hand
    planner = PlannerAgent(horizon=2)
    env = compenv.make("synth-012", privileged=True)
    _, info = env.reset(seed=3)
    proc, tokens = planner.process, np.array([env.unwrapped.task.token_ids])
    best = max(
        ((a, b) for a in range(3) for b in range(3)),
        key=lambda ab: sum(proc.emit(s)[1][0] for s in _means(proc, info["latent"][None], ab, tokens)),
    )
    assert planner.plan(info["latent"][None], tokens)[0] == best[0]
    env.close()


def _means(proc, latent, actions, tokens):
    out = []
    for a in actions:
        latent = proc.transition_mean(latent, np.array([a]), tokens)
        out.append(latent)
    return out


def test_adaptation_curves_of_a_return_scored_split(tmp_path):
    report = compenv.evaluate_adaptation(
        "random", "synthetic", budgets=(0, 20), episodes=2, tasks=["synth-012"], progress=False
    )
    assert report.metric == "return" and report.adapted
    rows = report.curves["synth-012"]
    assert [r["budget"] for r in rows] == [0, 20] and all(r["success"] is None for r in rows)
    assert rows[0]["score"] == rows[0]["mean_return"]
    assert report.auc()["synth-012"] == pytest.approx((rows[0]["score"] + rows[1]["score"]) / 2)
    assert "scored by return" in report.table()
    back = AdaptationReport.from_json(report.to_json(tmp_path / "a.json"))
    assert back.curves == report.curves and back.metric == "return"
