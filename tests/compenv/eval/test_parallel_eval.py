"""Evaluation without lockstep (stepping="episodes"): whole tasks in worker processes, the same records
as sync mode; the choice of stepping; errors from workers; the guard against an unguarded main module."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import numpy as np
import pytest

import compenv
from compenv.cli import main
from compenv.envs.vector import UNGUARDED_MAIN_MESSAGE
from compenv.eval.evaluation import AgentActionError, resolve_stepping
from compenv.reference import ExpertAgent, PlannerAgent, RandomAgent

STATE = {"obs_mode": "state"}
TASKS = ["button-press", "push", "door-open"]


def _records(agent, **kwargs):
    kwargs = {"phase": "all", "tasks": TASKS, "episodes": 2, "progress": False, **STATE, **kwargs}
    return compenv.evaluate(agent, "wm3c", **kwargs)


@pytest.mark.slow
@pytest.mark.parametrize("agent", ["expert", "random"])
def test_episodes_in_workers_give_the_sync_records_to_the_last_digit(agent):
    # known answer: the sync run's records (the random agent's per-task copy carries its generator
    # from one episode to the next, so each task must run whole, in order, on a copy of the agent as given)
    sync = _records(agent)
    assert sync.stamp["stepping"] == "lockstep"
    pooled = _records(agent, vectorization_mode="async", num_envs=2)
    assert pooled.stamp["stepping"] == "episodes" and pooled.stamp["num_envs"] == 2
    assert pooled.episodes == sync.episodes
    assert [e.episode_return for e in pooled.episodes] == [e.episode_return for e in sync.episodes]
    in_process = _records(agent, stepping="episodes")
    assert in_process.stamp["stepping"] == "episodes" and in_process.episodes == sync.episodes
    lockstep = _records(agent, vectorization_mode="async", stepping="lockstep", num_envs=2)
    assert lockstep.stamp["stepping"] == "lockstep" and lockstep.episodes == sync.episodes
    if agent == "random":  # the known answer tells tasks apart: a shared copy would draw other actions
        assert len({e.episode_return for e in sync.episodes}) == len(sync.episodes)


def test_the_planner_in_workers_gives_its_unbatched_sync_records():
    kwargs = {"tasks": ["synth-012", "synth-120", "synth-201"], "episodes": 2, "progress": False}
    sync = compenv.evaluate("planner:2", "synthetic", batched=False, **kwargs)
    pooled = compenv.evaluate("planner:2", "synthetic", vectorization_mode="async", stepping="episodes", **kwargs)
    assert pooled.stamp["stepping"] == "episodes" and pooled.stamp["privileged"]
    assert pooled.stamp["batched_acting"] is False and pooled.episodes == sync.episodes


class Stateless:
    """No clone(): it cannot say it may be copied."""

    def act(self, obs, info):
        return np.zeros(4, np.float32)


class Unpicklable(Stateless):
    def __init__(self):
        self.fn = lambda x: x

    def clone(self):
        return self


class Batched:
    def clone(self):
        return Batched()

    def start_batch(self, tasks):
        pass

    def act(self, obs, info):
        return np.zeros(4, np.float32)

    def act_batch(self, obs, infos):
        return np.zeros((len(infos), 4), np.float32)


def test_auto_stepping_runs_whole_episodes_only_for_copyable_unbatched_agents_in_async():
    for agent in (ExpertAgent(), RandomAgent(0), PlannerAgent(horizon=1)):
        assert resolve_stepping(agent, "sync") == "lockstep"
    assert resolve_stepping(ExpertAgent(), "async") == "episodes"
    assert resolve_stepping(RandomAgent(0), "async") == "episodes"
    # batched acting is what pays for the planner (one search for all envs): lockstep, unless asked
    assert resolve_stepping(PlannerAgent(horizon=1), "async") == "lockstep"
    assert resolve_stepping(PlannerAgent(horizon=1), "async", batched=False) == "episodes"
    assert resolve_stepping(Batched(), "async") == "lockstep"
    assert resolve_stepping(Batched(), "async", "episodes") == "episodes"
    assert resolve_stepping(Stateless(), "async") == "lockstep"
    assert resolve_stepping(Unpicklable(), "async") == "lockstep"
    assert resolve_stepping(ExpertAgent(), "async", "lockstep") == "lockstep"


def test_bad_steppings_are_refused_with_what_is_allowed(capsys):
    with pytest.raises(ValueError, match="has no clone\\(\\) method"):
        resolve_stepping(Stateless(), "async", "episodes")
    with pytest.raises(ValueError, match="does not pickle"):
        resolve_stepping(Unpicklable(), "async", "episodes")
    with pytest.raises(ValueError, match="unknown stepping 'whole'; allowed: auto, lockstep, episodes"):
        compenv.evaluate("expert", "wm3c", stepping="whole", progress=False, **STATE)
    with pytest.raises(ValueError, match="unknown vectorization_mode 'threads'; allowed: sync, async"):
        compenv.evaluate("expert", "wm3c", vectorization_mode="threads", progress=False, **STATE)
    with pytest.raises(SystemExit) as exit_info:
        main(["eval", "--agent", "expert", "--stepping", "whole"])
    assert exit_info.value.code == 2
    assert "--stepping: invalid choice: 'whole' (choose from 'auto', 'lockstep', 'episodes')" in capsys.readouterr().err


class BadAfterTwo(RandomAgent):
    """Random actions, then a wrong shape at step 3 of its first episode."""

    def reset(self, task):
        super().reset(task)
        self.steps = 0

    def act(self, obs, info):
        self.steps += 1
        return np.zeros(3) if self.steps == 3 else super().act(obs, info)


def test_an_error_in_a_worker_reaches_the_caller_with_its_type_and_task():
    with pytest.raises(AgentActionError, match="step 3: the agent returned an action of shape \\(3,\\)") as caught:
        compenv.evaluate(
            BadAfterTwo(0), "wm3c", tasks=TASKS[:2], phase="all", episodes=1, vectorization_mode="async",
            progress=False, **STATE,
        )  # fmt: skip
    assert any("in the evaluation worker of task" in note for note in caught.value.__notes__)


UNGUARDED = {
    "make_task_vec": """
        from compenv.envs.vector import make_task_vec
        vec = make_task_vec(["reach", "push"], "async", obs_mode="state")
        vec.close()
    """,
    "evaluate": """
        import compenv
        compenv.evaluate("random", "wm3c", phase="all", tasks=["push", "door-open"], episodes=1,
                         vectorization_mode="async", progress=False, obs_mode="state")
    """,
}


@pytest.mark.parametrize("starts", sorted(UNGUARDED))
def test_an_unguarded_main_module_gets_one_clear_error(tmp_path, starts):
    script = tmp_path / "unguarded.py"
    script.write_text(textwrap.dedent(UNGUARDED[starts]) + 'print("finished")\n')
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert out.returncode != 0 and "finished" not in out.stdout
    assert out.stderr.count(UNGUARDED_MAIN_MESSAGE) == 1, out.stderr
    assert "UnguardedMainError" in out.stderr
    for noise in ("ConnectionResetError", "bootstrapping phase", "BrokenPipeError", "EOFError"):
        assert noise not in out.stderr, out.stderr
    # the same code under the guard runs
    guarded = "if __name__ == '__main__':\n" + textwrap.indent(textwrap.dedent(UNGUARDED[starts]), "    ")
    script.write_text(guarded + '    print("finished")\n')
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert out.returncode == 0 and out.stdout.strip().endswith("finished"), out.stderr
