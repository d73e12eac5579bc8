"""Every report names its agent and fingerprints what was evaluated; different agents never merge."""

from __future__ import annotations

import copy
import dataclasses
import hashlib

import numpy as np
import pytest

import compenv
from compenv.eval.identity import agent_fingerprint
from compenv.eval.report import Report, ReportError

STATE = {"obs_mode": "state"}


class Pusher:
    """An agent with an argument (its fingerprint holds it)."""

    def __init__(self, push: float = 0.0):
        self.push = push

    def act(self, obs, info):
        return np.full(4, self.push)


class Described:
    def describe(self) -> str:
        return "described agent v2"

    def act(self, obs, info):
        return np.zeros(4)


@pytest.fixture(scope="module")
def one_report(tmp_path_factory):
    path = tmp_path_factory.mktemp("split") / "tiny.yaml"
    path.write_text(
        "name: tiny\nfamily: metaworld\ntrain: [door-close, window-open]\n"
        "test:\n  - {task: door-open, kind: recombination}\n"
    )
    return path, compenv.evaluate(Pusher, path, episodes=1, progress=False, **STATE)


def with_seed(report: Report, seed: int, **stamp) -> Report:
    """The same report as if evaluated with another seed (its stamp changed by ``stamp``)."""
    episodes = [dataclasses.replace(e, seed=seed) for e in report.episodes]
    return Report(copy.deepcopy(report.split), episodes, {**report.stamp, "seeds": [seed], **stamp})


def test_reports_carry_a_name_and_a_fingerprint(one_report):
    split, report = one_report
    assert report.stamp["agent_name"] == report.stamp["agent"] == "test_agent_identity.Pusher"
    assert report.stamp["agent_fingerprint"].startswith("sha256:") and len(report.stamp["agent_fingerprint"]) == 71
    named = compenv.evaluate(Described(), split, episodes=1, progress=False, name="  mine ", **STATE)
    assert named.stamp["agent_name"] == "mine" and named.stamp["agent"] == "described agent v2"
    back = Report.from_json(named.to_json(split.parent / "named.json"))
    assert back.stamp["agent_name"] == "mine" and back.stamp["agent_fingerprint"] == named.stamp["agent_fingerprint"]
    for bad in ("", "  ", 3):
        with pytest.raises(ValueError, match="name must be a non-empty string"):
            compenv.evaluate("random", split, episodes=1, progress=False, name=bad, **STATE)


def test_the_fingerprint_is_what_was_evaluated(tmp_path):
    pusher = Pusher()
    same = agent_fingerprint(Pusher, pusher, {"push": 0.5})
    assert same == agent_fingerprint(Pusher, pusher, {"push": 0.5})
    assert same != agent_fingerprint(Pusher, pusher, {"push": 0.25})  # other arguments, another agent
    assert agent_fingerprint("mod:make", pusher, {}) != agent_fingerprint("mod:other", pusher, {})
    assert agent_fingerprint("a/b/mod.py:make", pusher, {}) == agent_fingerprint("mod:make", pusher, {})
    assert agent_fingerprint("random", pusher) != agent_fingerprint("expert", pusher)

    class Own(Pusher):
        fingerprint = "ckpt:1234"

    assert agent_fingerprint(Own, Own()) == "ckpt:1234"
    model = tmp_path / "m.zip"
    model.write_bytes(b"weights")
    loaded = Pusher()
    loaded.source = model
    assert agent_fingerprint("sb3:PPO:m.zip", loaded) == "sha256:" + hashlib.sha256(b"weights").hexdigest()


def test_two_sb3_models_of_one_algorithm_do_not_merge(tmp_path, one_report):
    from stable_baselines3 import PPO

    split, _ = one_report
    env = compenv.make("door-open", obs_mode="state")
    reports = []
    for seed in (0, 1):
        model = PPO("MlpPolicy", env, n_steps=64, seed=seed, device="cpu")
        model.save(tmp_path / f"ppo{seed}.zip")
        spec = f"sb3:PPO:{tmp_path / f'ppo{seed}.zip'}"
        reports.append(compenv.evaluate(spec, split, episodes=1, progress=False, **STATE))
    in_memory = compenv.evaluate(model, split, episodes=1, progress=False, **STATE)
    env.close()
    a, b = reports
    assert a.stamp["agent_name"] == b.stamp["agent_name"] == "sb3:PPO"
    assert a.stamp["agent_fingerprint"] != b.stamp["agent_fingerprint"]
    assert in_memory.stamp["agent_fingerprint"] not in (a.stamp["agent_fingerprint"], b.stamp["agent_fingerprint"])
    b = with_seed(b, 1)  # even on other seeds: two models, not two seeds of one
    with pytest.raises(ReportError, match=r"different agents: 'sb3:PPO' \(sha256:.*\) and 'sb3:PPO' .*fingerprints"):
        Report.merge([a, b])


def test_one_agents_seeds_merge_and_other_names_do_not(one_report):
    _, report = one_report
    merged = Report.merge([report, with_seed(report, 1)])
    assert merged.seeds == [0, 1] and merged.stamp["agent_fingerprint"] == report.stamp["agent_fingerprint"]
    with pytest.raises(ReportError, match=r"'test_agent_identity.Pusher' .* and 'other' .*have different names"):
        Report.merge([report, with_seed(report, 1, agent_name="other")])


def test_the_duplicate_episode_error_suggests_runs_only_for_one_agent(one_report):
    _, report = one_report
    with pytest.raises(ReportError, match="appears twice; if these are training runs of one agent, name each run"):
        Report.merge([report, report])


def test_reports_without_identity_load_and_merge_as_before(one_report, tmp_path):
    _, report = one_report
    old = report.to_dict()
    for key in ("agent_name", "agent_fingerprint"):
        del old["stamp"][key]
    first = Report.from_dict(old)
    second = Report.from_dict({**old, "episodes": [dict(e, seed=1) for e in old["episodes"]]})
    assert Report.merge([first, second]).seeds == [0, 1]
    with pytest.raises(ReportError, match="do not say whether they are of one agent"):
        Report.merge([first, first])
    other = Report.from_dict({**old, "stamp": {**old["stamp"], "agent": "sb3:PPO"}})
    with pytest.raises(ReportError, match="different agents: 'test_agent_identity.Pusher' and 'sb3:PPO'"):
        Report.merge([first, other])


def test_training_runs_of_one_agent_merge_each_with_its_own_fingerprint(one_report):
    _, report = one_report

    def run_of(name: str, fingerprint: str) -> Report:
        episodes = [dataclasses.replace(e, run=name) for e in report.episodes]
        stamp = {**report.stamp, "runs": [name], "agent_fingerprint": fingerprint}
        return Report(copy.deepcopy(report.split), episodes, stamp)

    a, b, c = run_of("a", "sha256:aa"), run_of("b", "sha256:bb"), run_of("c", "sha256:cc")
    both = Report.merge([a, b])  # two checkpoints, named apart as runs: one agent's runs
    assert both.runs == ["a", "b"] and both.stamp["agent_fingerprints"] == {"a": "sha256:aa", "b": "sha256:bb"}
    assert both.stamp["agent_fingerprint"] not in ("sha256:aa", "sha256:bb")
    assert Report.merge([both, c]).stamp["agent_fingerprints"]["c"] == "sha256:cc"
    other_a = with_seed(run_of("a", "sha256:xx"), 1)  # run 'a' again, on other episodes, but another checkpoint
    with pytest.raises(ReportError, match="evaluated other things .fingerprints. as run 'a'"):
        Report.merge([both, other_a])
    assert Report.merge([a, with_seed(a, 1)]).stamp["agent_fingerprint"] == "sha256:aa"
