"""CompSynth's constant-action references: ``constant:K`` and the best single / per-task constant action."""

from __future__ import annotations

import gymnasium as gym
import pytest

import compenv
from compenv.eval.adapters import AgentSpecError, as_agent
from compenv.eval.records import EpisodeRecord
from compenv.eval.report import Report
from compenv.reference import ConstantAgent, best_constant_actions

ENV = {"process_seed": 5, "process_config": {"action_strength": 2.0, "action_binding": 0.8}}
TASKS = ["synth-000", "synth-012"]


def _rollout(task: str, reset_seed: int, action: int) -> float:
    """The return of ``action`` at every step, stepped by hand on a fresh env."""
    env = gym.make(f"CompSynth/{task}-v0", **ENV)
    env.reset(seed=reset_seed)
    total, done = 0.0, False
    while not done:
        _, reward, terminated, truncated, _ = env.step(action)
        total += float(reward)
        done = terminated or truncated
    env.close()
    return total


def test_constant_agent_episodes_are_the_hand_rollouts_of_its_action():
    reports = {
        k: compenv.evaluate(f"constant:{k}", "synthetic", phase="all", tasks=TASKS, episodes=2, progress=False, **ENV)
        for k in (0, 2)
    }
    for k, report in reports.items():
        assert report.stamp["agent"] == f"constant(action={k})"
        for e in report.episodes:
            assert e.episode_return == pytest.approx(_rollout(e.task, e.reset_seed, k), rel=1e-5, abs=1e-4)
    # the two actions differ on these bound-action tasks, so the rollout check can tell them apart
    assert [e.episode_return for e in reports[0].episodes] != pytest.approx(
        [e.episode_return for e in reports[2].episodes]
    )


def _report(means: dict[str, list[float]], agent: str) -> Report:
    episodes = [
        EpisodeRecord(task, i, 0, 100 + i, None, value, 50, None)
        for task, values in means.items()
        for i, value in enumerate(values)
    ]
    split = {"name": "synthetic", "train": ["a"], "test": ["b"], "kinds": {"a": "train", "b": "recombination"}}
    return Report(split, episodes, {"agent": agent, "scored_by": "return"})


def test_best_constant_actions_picks_the_single_best_and_each_tasks_best():
    # task a: action 1 best (5.0); task b: action 0 best (4.0); over tasks: 0 -> 2.5, 1 -> 3.0, 2 -> 2.0
    reports = {
        0: _report({"a": [1.0, 1.0], "b": [4.0, 4.0]}, "constant:0"),
        1: _report({"a": [5.0, 5.0], "b": [1.0, 1.0]}, "constant:1"),
        2: _report({"a": [2.0, 2.0], "b": [2.0, 2.0]}, "constant:2"),
    }
    best = best_constant_actions(reports)
    assert best["single"] == 1
    assert best["per_task"] == {"a": 1, "b": 0}
    per_task = best["report"].per_task()
    assert per_task["a"]["score"] == pytest.approx(5.0) and per_task["b"]["score"] == pytest.approx(4.0)
    assert best["report"].stamp["agent"] == "constant:per-task"
    # ties go to the lowest action
    tie = best_constant_actions(
        {1: _report({"a": [3.0], "b": [3.0]}, "c1"), 0: _report({"a": [3.0], "b": [3.0]}, "c0")}
    )
    assert tie["single"] == 0 and tie["per_task"] == {"a": 0, "b": 0}


def test_best_constant_actions_refuses_reports_of_other_tasks():
    with pytest.raises(ValueError, match="constant:1 has tasks"):
        best_constant_actions({0: _report({"a": [1.0], "b": [1.0]}, "c0"), 1: _report({"a": [1.0]}, "c1")})
    with pytest.raises(ValueError, match="at least one"):
        best_constant_actions({})


@pytest.mark.parametrize("spec", ["constant:3", "constant:x", "constant:", "constant:-1"])
def test_bad_constant_specs_name_the_value_and_what_is_allowed(spec):
    with pytest.raises(AgentSpecError, match=r"constant:0.*constant:1.*constant:2"):
        as_agent(spec)


def test_the_constant_agent_refuses_a_metaworld_task():
    with pytest.raises(ValueError, match="family 'metaworld'"):
        ConstantAgent(1).reset("button-press")
