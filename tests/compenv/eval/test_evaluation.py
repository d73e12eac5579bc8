"""The evaluation protocol: episodes, agents, reports, merging, adaptation, files and bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest

import compenv
from compenv.eval.adaptation import AdaptationReport
from compenv.eval.adapters import AgentSpecError
from compenv.eval.loop import AgentActionError, episode_seed
from compenv.eval.plots import write_report
from compenv.eval.report import EpisodeRecord, Report, ReportError
from compenv.eval.stats import interquartile_mean
from compenv.io import atomic_write_text

STATE = {"obs_mode": "state"}  # no rendering: the protocol's logic is what these tests check


@pytest.fixture(scope="module")
def expert_report(tmp_path_factory):
    path = tmp_path_factory.mktemp("split") / "tiny.yaml"
    path.write_text(
        "name: tiny\nfamily: metaworld\ntrain: [door-close, window-open]\n"
        "test:\n  - {task: door-open, kind: recombination}\n"
    )
    return compenv.evaluate("expert", path, phase="all", episodes=2, progress=False, **STATE), path


def test_expert_scores_high_and_random_near_zero(expert_report):
    report, split = expert_report
    assert report.tasks == ["door-close", "window-open", "door-open"]
    assert report.aggregates()["train"]["mean"] >= 0.5 and report.per_task()["door-open"]["success"] == 1.0
    random = compenv.evaluate("random", split, phase="all", episodes=2, progress=False, **STATE)
    assert random.aggregates()["test"]["mean"] == 0.0 and random.aggregates()["train"]["mean"] <= 0.25
    # every agent meets the same initial states
    assert [e.reset_seed for e in random.episodes] == [e.reset_seed for e in report.episodes]
    rec = report.episodes[0]
    assert rec.length == 250 and rec.success == (rec.first_success_step is not None)


def test_same_seed_same_report_and_seeds_change_episodes(expert_report):
    report, split = expert_report
    again = compenv.evaluate("expert", split, phase="all", episodes=2, progress=False, **STATE)
    assert again.episodes == report.episodes
    assert again.per_task() == report.per_task()
    other = compenv.evaluate("expert", split, phase="test", episodes=2, seed=1, progress=False, **STATE)
    assert {e.reset_seed for e in other.episodes}.isdisjoint({e.reset_seed for e in report.episodes})


def test_episode_seeds_depend_on_digest_task_index_and_seed():
    base = episode_seed("abc", "door-open", 0, 0)
    assert base == episode_seed("abc", "door-open", 0, 0)
    assert (
        len(
            {
                base,
                episode_seed("abd", "door-open", 0, 0),
                episode_seed("abc", "door-close", 0, 0),
                episode_seed("abc", "door-open", 1, 0),
                episode_seed("abc", "door-open", 0, 1),
            }
        )
        == 5
    )


def test_async_evaluation_gives_the_same_episodes(expert_report):
    report, split = expert_report
    async_report = compenv.evaluate(
        "expert", split, phase="train", episodes=1, vectorization_mode="async", progress=False, **STATE
    )
    sync_train = [e for e in report.episodes if e.task != "door-open" and e.episode == 0]
    assert async_report.episodes == sync_train


def test_stamp_says_what_affects_results(expert_report):
    report, split = expert_report
    stamp = report.stamp
    assert stamp["split"] == "tiny" and stamp["split_digest"] == compenv.load_split(split).digest
    assert stamp["env_kwargs"]["obs_mode"] == "state" and stamp["env_kwargs"]["action_repeat"] == 2
    assert set(stamp["versions"]) == {"compenv", "metaworld", "mujoco", "gymnasium", "numpy"}
    assert stamp["render"] == {"backend": None, "quality": "fast"}  # state mode renders nothing
    assert stamp["agent"] == "expert" and stamp["date"] and stamp["phases"] == ["train", "test"]


def test_json_round_trip(expert_report, tmp_path):
    report, _ = expert_report
    path = report.to_json(tmp_path / "deep" / "r.json")
    back = Report.from_json(path)
    assert back.episodes == report.episodes and back.stamp == report.stamp
    assert back.to_dict() == report.to_dict()
    data = json.loads(path.read_text())
    assert data["summary"]["per_task"]["door-open"]["success"] == 1.0
    with pytest.raises(ReportError, match="not a compenv report"):
        (tmp_path / "x.json").write_text('{"format": "other"}')
        Report.from_json(tmp_path / "x.json")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        Report.from_json(tmp_path / "missing.json")


class _PressThenLeave:
    """Meta-World's scripted button-press for 60 steps (it presses the button by about step 31), then
    the hand pulls back towards the robot and the button springs out again."""

    privileged = True  # the expert reads the true state

    def __init__(self):
        from compenv.reference import ExpertAgent

        self.expert, self.t = ExpertAgent(), 0

    def reset(self, task):
        self.expert.reset(task)
        self.t = 0

    def act(self, obs, info=None):
        self.t += 1
        return self.expert.act(obs, info) if self.t <= 60 else np.array([0.0, -1.0, 0.0, 0.0], dtype=np.float32)


def test_records_say_whether_the_last_step_succeeded(tmp_path):
    """Success at some step and at the last step are two criteria (the suite scores the first):
    pressed and left, button-press succeeds at some step and not at the end; the expert, at both."""
    kw = dict(split="wm3c", phase="train", tasks=["button-press"], episodes=1, progress=False, **STATE)
    left = compenv.evaluate(_PressThenLeave(), **kw).episodes[0]
    assert (left.success, left.final_success) == (True, False)
    assert left.first_success_step is not None and left.first_success_step < 60
    held = compenv.evaluate("expert", **kw)
    assert (held.episodes[0].success, held.episodes[0].final_success) == (True, True)
    back = Report.from_json(held.to_json(tmp_path / "r.json"))
    assert back.episodes[0].final_success is True
    # a record written before the field existed loads, with the criterion unknown
    data = json.loads((tmp_path / "r.json").read_text())
    del data["episodes"][0]["final_success"]
    (tmp_path / "old.json").write_text(json.dumps(data))
    assert Report.from_json(tmp_path / "old.json").episodes[0].final_success is None


def _records(task_rates: dict[str, list[int]], seed: int = 0) -> list[EpisodeRecord]:
    return [
        EpisodeRecord(task, i, seed, i, bool(s), float(s), 250, 10 if s else None)
        for task, successes in task_rates.items()
        for i, s in enumerate(successes)
    ]


def _report(task_rates, kinds, seed=0, digest="d1", agent="a"):
    tokens = {t: {"verb": t.split("-")[1], "object": t.split("-")[0]} for t in kinds}
    split = {"name": "s", "digest": digest, "family": "metaworld", "kinds": kinds, "tokens": tokens}
    stamp = {"agent": agent, "env_kwargs": {"obs_mode": "state"}, "phases": ["train", "test"], "seeds": [seed]}
    return Report(split, _records(task_rates, seed), stamp)


def test_aggregates_gap_and_per_token_known_answers():
    kinds = {"door-open": "train", "drawer-open": "train", "door-close": "recombination", "lid-close": "novel"}
    r = _report(
        {
            "door-open": [1] * 8 + [0] * 2,
            "drawer-open": [1] * 6 + [0] * 4,
            "door-close": [1] * 5 + [0] * 5,
            "lid-close": [0] * 10,
        },
        kinds,
    )
    agg = r.aggregates()
    assert agg["train"]["mean"] == pytest.approx(0.7)
    assert agg["recombination"]["mean"] == pytest.approx(0.5) and agg["novel"]["mean"] == 0.0
    assert agg["test"]["mean"] == pytest.approx(0.25)
    gap = agg["gap"]
    assert gap["test"]["ratio"] == pytest.approx(0.25 / 0.7) and gap["test"]["difference"] == pytest.approx(-0.45)
    assert gap["recombination"]["ratio"] == pytest.approx(0.5 / 0.7) and gap["novel"]["difference"] == pytest.approx(
        -0.7
    )
    for kind in ("test", "recombination", "novel"):
        lo, hi = gap[kind]["ratio_ci"]
        assert lo < gap[kind]["ratio"] < hi or gap[kind]["ratio"] == 0.0 == lo
        lo, hi = gap[kind]["difference_ci"]
        assert lo < gap[kind]["difference"] < hi
    per_task = r.per_task()
    assert per_task["door-open"]["ci"][0] < 0.8 < per_task["door-open"]["ci"][1]
    assert per_task["door-open"]["ci_method"] == "wilson"
    tokens = r.per_token()
    assert tokens["object"]["door"] == {"train_success": 0.8, "test_success": 0.5, "train_tasks": 1, "test_tasks": 1}
    assert tokens["verb"]["open"]["test_success"] is None


def test_interquartile_mean():
    assert interquartile_mean([0, 1, 1, 1, 1, 1, 1, 100]) == 1.0
    assert interquartile_mean([0.2, 0.4]) == pytest.approx(0.3)


def test_merge_seeds_and_refuse_mixtures():
    kinds = {"door-open": "train", "door-close": "recombination"}
    a = _report({"door-open": [1, 1], "door-close": [0, 1]}, kinds, seed=0)
    b = _report({"door-open": [1, 0], "door-close": [1, 1]}, kinds, seed=1)
    merged = Report.merge([a, b])
    assert merged.seeds == [0, 1] and len(merged.episodes) == 8
    assert merged.per_task()["door-close"]["success"] == 0.75
    with pytest.raises(ReportError, match="different splits: 's' \\(digest d1\\).*'s' \\(digest d2\\)"):
        Report.merge([a, _report({"door-open": [1]}, {"door-open": "train"}, seed=2, digest="d2")])
    with pytest.raises(ReportError, match="different agents"):
        Report.merge([a, _report({"door-open": [1]}, {"door-open": "train"}, seed=2, agent="b")])
    with pytest.raises(ReportError, match="appears twice"):
        Report.merge([a, a])
    assert "mixed" not in merged.stamp
    b.stamp["versions"], a.stamp["versions"] = {"metaworld": "3.0.0"}, {"metaworld": "3.1.1"}
    mixed = Report.merge([a, b])
    assert mixed.stamp["mixed"] == {"versions": [{"metaworld": "3.1.1"}, {"metaworld": "3.0.0"}]}
    assert mixed.table().startswith("note: merged from reports that differ in versions")


def test_report_files_are_written(expert_report, tmp_path):
    report, _ = expert_report
    files = write_report(report, tmp_path / "out")
    for key in ("heatmap", "tasks", "tokens"):
        assert files[key].read_bytes()[:4] == b"\x89PNG" and files[key].stat().st_size > 5000
    text = files["markdown"].read_text()
    assert "## Per task" in text and "| door-open | recombination | 1.00 |" in text and "heatmap.png" in text
    assert Report.from_json(files["json"]).episodes == report.episodes


def test_atomic_writes_leave_the_old_file_when_writing_fails(tmp_path, monkeypatch):
    path = tmp_path / "r.json"
    atomic_write_text(path, "old")
    monkeypatch.setattr("os.replace", lambda *a: (_ for _ in ()).throw(OSError("disk full")))
    with pytest.raises(OSError, match="disk full"):
        atomic_write_text(path, "new")
    assert path.read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["r.json"]


def test_adapters_callable_and_sb3_model(tiny_split):
    calls = []

    def policy(obs, info):
        calls.append(info["task"])
        return np.zeros(4)

    report = compenv.evaluate(policy, tiny_split, phase="test", episodes=1, progress=False, **STATE)
    assert report.episodes[0].length == 250 and set(calls) == {"door-open"}
    one_arg = compenv.evaluate(lambda obs: np.zeros(4), tiny_split, episodes=1, progress=False, **STATE)
    assert one_arg.episodes[0].episode_return == report.episodes[0].episode_return

    from stable_baselines3 import PPO

    env = compenv.make("door-open", obs_mode="state")
    model = PPO("MlpPolicy", env, n_steps=64, seed=0, device="cpu")  # untrained is enough here
    env.close()
    sb3 = compenv.evaluate(model, tiny_split, phase="test", episodes=1, progress=False, **STATE)
    assert sb3.stamp["agent"] == "sb3:PPO" and sb3.episodes[0].length == 250


def test_agent_plugins_are_found_by_entry_point_name(tiny_split, monkeypatch):
    from importlib.metadata import EntryPoint

    from compenv.eval import adapters as protocol

    # a plugin whose loader is the factory loader itself: "via:MODULE:FACTORY" -> load_factory("MODULE:FACTORY")
    plugins = {
        "via": EntryPoint("via", "compenv.eval.adapters:load_factory", protocol.PLUGIN_GROUP),
        "broken": EntryPoint("broken", "no_such_module:load", protocol.PLUGIN_GROUP),
    }
    monkeypatch.setattr(protocol, "agent_plugins", lambda: plugins)
    report = compenv.evaluate("via:compenv.reference:RandomAgent", tiny_split, episodes=1, progress=False, **STATE)
    assert report.stamp["agent"] == "random" and len(report.episodes) == 1
    with pytest.raises(AgentSpecError, match="cannot load plugin 'broken'"):
        compenv.evaluate("broken:x", tiny_split, progress=False, **STATE)
    with pytest.raises(AgentSpecError, match="plugin 'via' raised AgentSpecError"):
        compenv.evaluate("via:nothing", tiny_split, progress=False, **STATE)
    with pytest.raises(
        AgentSpecError, match="not one of random, expert, planner, constant:K, sb3:ALGO:MODEL.zip, broken:ARG, via:ARG"
    ):
        compenv.evaluate("randm", tiny_split, progress=False, **STATE)


def test_bad_agents_and_arguments(tiny_split):
    with pytest.raises(
        AgentSpecError,
        match="'randm' is not one of random, expert.* and not of the form MODULE:FACTORY",
    ):
        compenv.evaluate("randm", tiny_split, progress=False, **STATE)
    with pytest.raises(AgentSpecError, match="cannot import module 'no_such_module'"):
        compenv.evaluate("no_such_module:make", tiny_split, progress=False, **STATE)
    with pytest.raises(AgentSpecError, match="has no .Nope. .its callables: .*ExpertAgent"):
        compenv.evaluate("compenv.reference:Nope", tiny_split, progress=False, **STATE)
    with pytest.raises(AgentSpecError, match="the class RandomAgent takes no argument 'nope' .*; it takes: seed"):
        compenv.evaluate("compenv.reference:RandomAgent", tiny_split, progress=False, agent_args={"nope": 1}, **STATE)
    with pytest.raises(AgentSpecError, match="cannot use int as an agent"):
        compenv.evaluate(3, tiny_split, progress=False, **STATE)
    with pytest.raises(ValueError, match="unknown split 'wm4c'. Did you mean 'wm3c'"):
        compenv.evaluate("random", "wm4c", progress=False, **STATE)
    with pytest.raises(ValueError, match="unknown phase 'val'; allowed: train, test, all"):
        compenv.evaluate("random", tiny_split, phase="val", progress=False, **STATE)
    with pytest.raises(ValueError, match="unknown environment settings \\['obs'\\]"):
        compenv.evaluate("random", tiny_split, progress=False, obs="state")


@pytest.mark.parametrize(
    ("action", "message"),
    [
        (np.zeros(3), r"task 'door-open', episode 0, step 1: .*shape \(3,\); expected \(4,\)"),
        (np.array([0, np.inf, 0, 0]), "task 'door-open', episode 0, step 1: .*non-finite action"),
    ],
)
def test_bad_actions_name_the_task_and_step(tiny_split, action, message):
    with pytest.raises(AgentActionError, match=message):
        compenv.evaluate(lambda obs: action, tiny_split, episodes=1, progress=False, **STATE)


def test_adaptation_with_random_and_expert(tiny_split, tmp_path):
    adapted = compenv.evaluate_adaptation(
        "random", tiny_split, budgets=(0, 20, 40), episodes=1, progress=False, **STATE
    )
    assert adapted.adapted and [r["budget"] for r in adapted.curves["door-open"]] == [0, 20, 40]
    assert adapted.auc()["door-open"] == 0.0 and "kind:recombination" in adapted.auc()
    zero_shot = compenv.evaluate_adaptation("expert", tiny_split, budgets=(0, 20), episodes=1, progress=False, **STATE)
    assert not zero_shot.adapted and [r["budget"] for r in zero_shot.curves["door-open"]] == [0]
    assert "zero-shot evaluation only" in zero_shot.table()
    back = AdaptationReport.from_json(zero_shot.to_json(tmp_path / "a.json"))
    assert back.curves == zero_shot.curves and back.adapted is False
    # the agent's identity, as evaluate stamps it: a name (given or described) and a fingerprint
    assert back.stamp["agent_name"] == "expert" and back.stamp["agent_fingerprint"].startswith("sha256:")
    named = compenv.evaluate_adaptation(
        "random", tiny_split, budgets=(0,), episodes=1, progress=False, name="mine", **STATE
    )
    assert named.stamp["agent_name"] == "mine"
    assert named.stamp["agent_fingerprint"] != back.stamp["agent_fingerprint"]
    with pytest.raises(ValueError, match="name must be a non-empty string"):
        compenv.evaluate_adaptation("random", tiny_split, budgets=(0,), progress=False, name=" ", **STATE)
    with pytest.raises(ValueError, match="budgets must be increasing"):
        compenv.evaluate_adaptation("random", tiny_split, budgets=(0, 50, 10), progress=False, **STATE)


def test_adapt_gets_a_fresh_env_of_the_task_and_each_increment(tiny_split):
    class Learner:
        def __init__(self):
            self.log = []

        def act(self, obs, info):
            return np.zeros(4)

        def adapt(self, task, env, steps):
            self.log.append((task.name, env.unwrapped.task.name, steps))
            Learner.seen.append(self.log[:])

    Learner.seen = []
    compenv.evaluate_adaptation(Learner(), tiny_split, budgets=(0, 30, 100), episodes=1, progress=False, **STATE)
    assert Learner.seen[-1] == [("door-open", "door-open", 30), ("door-open", "door-open", 70)]


def test_area_under_curve():
    rows = [{"budget": 0, "success": 0.0}, {"budget": 50, "success": 1.0}, {"budget": 100, "success": 1.0}]
    assert AdaptationReport.area_under_curve(rows) == pytest.approx(0.75)
    assert AdaptationReport.area_under_curve(rows[:1]) == 0.0


def test_a_task_ci_depends_on_its_own_episodes_only():
    kinds = {"door-open": "train", "door-close": "recombination", "lid-close": "novel"}
    a = _report({"door-open": [1, 0, 1, 1, 0, 1, 0], "door-close": [0, 1, 1, 0, 1, 0, 0]}, kinds, seed=0)
    b = _report({"door-open": [0, 0, 1, 1, 1, 0, 1], "lid-close": [1, 0, 0]}, kinds, seed=1)
    ab, ba = Report.merge([a, b]), Report.merge([b, a])
    assert ab.per_task()["door-open"]["ci"] == ba.per_task()["door-open"]["ci"]
    alone = _report({"door-open": [1, 0, 1, 1, 0, 1, 0]}, {"door-open": "train"}, seed=0)
    assert alone.per_task()["door-open"]["ci"] == a.per_task()["door-open"]["ci"]  # other tasks do not matter
    assert ab.aggregates() == ba.aggregates()


@pytest.mark.slow
def test_evaluation_copies_stateful_agents_and_seeds_the_adaptation_env(tiny_split):
    class Counting:
        def __init__(self):
            self.resets = 0

        def reset(self, task):
            self.resets += 1

        def act(self, obs, info):
            return np.zeros(4)

        def adapt(self, task, env, steps):
            Counting.adapt_seeds.append(env.unwrapped.np_random_seed)

    Counting.adapt_seeds = []
    agent = Counting()
    compenv.evaluate(agent, tiny_split, episodes=2, num_envs=1, progress=False, **STATE)
    assert agent.resets == 0  # one env or many, the caller's agent is left as it was
    report = compenv.evaluate(agent, tiny_split, phase="all", episodes=1, num_envs=2, progress=False, **STATE)
    assert report.stamp["num_envs"] == 2
    for _ in range(2):
        compenv.evaluate_adaptation(agent, tiny_split, budgets=(0, 5, 10), episodes=1, progress=False, **STATE)
    first, second = Counting.adapt_seeds[:2], Counting.adapt_seeds[2:]
    assert first == second and len(set(first)) == 2 and all(s is not None and s >= 0 for s in first)
    assert agent.resets == 0  # adaptation learned on copies; evaluations ran on copies of those
