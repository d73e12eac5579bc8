"""Batched acting: ``start_batch(tasks)`` then one ``act_batch(obs, infos)`` per step for all envs side by side."""

from __future__ import annotations

import numpy as np
import pytest

import compenv
from compenv.eval.agent_api import acts_batched
from compenv.eval.loop import AgentActionError
from compenv.reference import PlannerAgent

STATE = {"obs_mode": "state"}
SYNTH = ["synth-000", "synth-012", "synth-201"]


class BatchedZeros:
    """Acts with zeros for every env; records what the evaluation loop handed it."""

    name = "batched-zeros"
    calls: list = []
    starts: list = []

    def act(self, obs, info):
        raise AssertionError("act must not be called when act_batch exists")

    def start_batch(self, tasks):
        type(self).starts.append([t.name for t in tasks])

    def act_batch(self, obs, infos):
        type(self).calls.append((np.asarray(obs).shape, [i["task"] for i in infos]))
        return np.zeros((len(infos), 4), dtype=np.float32)


@pytest.mark.slow
def test_batched_agent_gets_one_call_per_step_for_all_envs(tiny_split):
    BatchedZeros.calls, BatchedZeros.starts = [], []
    agent = BatchedZeros()
    report = compenv.evaluate(agent, tiny_split, phase="all", episodes=2, progress=False, **STATE)
    assert BatchedZeros.starts == [["door-close", "window-open", "door-open"]] * 2  # once per episode
    length = report.episodes[0].length
    assert len(BatchedZeros.calls) == 2 * length  # one call per step, all envs together
    shape, tasks = BatchedZeros.calls[0]
    assert shape == (3, 39) and tasks == ["door-close", "window-open", "door-open"]
    assert report.stamp["batched_acting"] is True
    # the same episodes as the per-env path with the same (deterministic) actions
    unbatched = compenv.evaluate(lambda obs: np.zeros(4), tiny_split, phase="all", episodes=2, progress=False, **STATE)
    assert [(e.task, e.reset_seed, e.episode_return) for e in report.episodes] == [
        (e.task, e.reset_seed, e.episode_return) for e in unbatched.episodes
    ]
    # num_envs chunks: one batch per chunk
    BatchedZeros.starts = []
    compenv.evaluate(agent, tiny_split, phase="all", episodes=1, num_envs=2, progress=False, **STATE)
    assert BatchedZeros.starts == [["door-close", "window-open"], ["door-open"]]


def test_batched_and_per_env_planner_give_identical_episodes():
    planner = PlannerAgent(horizon=2)
    assert acts_batched(planner)
    batched = compenv.evaluate(planner, "synthetic", phase="all", tasks=SYNTH, episodes=2, progress=False)
    single = compenv.evaluate(planner, "synthetic", phase="all", tasks=SYNTH, episodes=2, progress=False, batched=False)
    assert batched.episodes == single.episodes
    assert batched.stamp["batched_acting"] and not single.stamp["batched_acting"]
    assert planner._tokens is None  # the caller's agent was copied, never started


def test_actions_of_envs_whose_episode_ended_are_ignored():
    import gymnasium as gym

    from compenv.eval.loop import _batch_actions

    class Garbage:
        def act_batch(self, obs, infos):
            return np.array([2, 99, 1])  # env 1's episode has ended: its action is not checked

    specs = [compenv.get_task(t) for t in SYNTH]
    done = np.array([False, True, False])
    info = {"task": np.array(SYNTH), "_task": np.ones(3, dtype=bool)}
    where = {"space": gym.spaces.Discrete(3), "specs": specs, "lengths": np.zeros(3), "episode": 0}
    actions = _batch_actions(Garbage(), np.zeros((3, 6)), info, done, **where)
    assert actions.tolist() == [2, 0, 1]
    with pytest.raises(AgentActionError, match="task 'synth-012'"):
        _batch_actions(Garbage(), np.zeros((3, 6)), info, ~done, **where)


def test_bad_batches_name_the_tasks():
    class WrongCount:
        def start_batch(self, tasks):
            pass

        def act_batch(self, obs, infos):
            return np.zeros(len(infos) + 1, dtype=np.int64)

        def act(self, obs, info):
            return 0

    with pytest.raises(AgentActionError, match=r"act_batch returned actions of shape \(4,\); expected \(3, ...\)"):
        compenv.evaluate(WrongCount(), "synthetic", phase="all", tasks=SYNTH, episodes=1, progress=False)

    class OutOfRange(WrongCount):
        def act_batch(self, obs, infos):
            return np.array([0, 7, 0])

    with pytest.raises(AgentActionError, match="task 'synth-012', episode 0, step 1"):
        compenv.evaluate(OutOfRange(), "synthetic", phase="all", tasks=SYNTH, episodes=1, progress=False)
    # without the batched path, act is used
    report = compenv.evaluate(OutOfRange(), "synthetic", tasks=["synth-012"], episodes=1, batched=False, progress=False)
    assert report.episodes[0].length == 50 and report.stamp["batched_acting"] is False
