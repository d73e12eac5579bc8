"""Guards of the protocol: the true state reaches only agents that read it; bad input fails early and clearly."""

from __future__ import annotations

import numpy as np
import pytest

import compenv
from compenv.eval import loop

STATE = {"obs_mode": "state"}


class Recording:
    """A pixel-style agent that records the info keys it was handed."""

    def __init__(self, action=None, privileged=False):
        self.keys, self.action, self.privileged = set(), action, privileged

    def clone(self):
        return self  # one recorder for every env

    def reset(self, task):
        pass

    def act(self, obs, info):
        self.keys |= set(info)
        return np.zeros(4, dtype=np.float32) if self.action is None else self.action


@pytest.mark.slow
def test_an_unprivileged_agent_never_sees_the_true_state(tiny_split):
    agent = Recording()
    report = compenv.evaluate(agent, tiny_split, episodes=1, progress=False, size=16)
    assert "state" not in agent.keys and {"success", "token_ids", "verb", "object"} <= agent.keys
    assert report.stamp["privileged"] is False and "privileged" not in report.stamp["env_kwargs"]
    asked = Recording()
    report = compenv.evaluate(asked, tiny_split, episodes=1, progress=False, privileged=True, **STATE)
    assert "state" in asked.keys and report.stamp["privileged"] is True
    expert = compenv.evaluate("expert", tiny_split, episodes=1, progress=False, **STATE)
    assert expert.stamp["privileged"] is True and expert.episodes[0].success


def test_compmw_envs_put_the_state_in_info_only_when_privileged():
    quiet = compenv.make("reach", obs_mode="state", privileged=False)
    _, info = quiet.reset(seed=0)
    assert "state" not in info and "state" not in quiet.step(np.zeros(4))[4]
    agent = compenv.ExpertAgent()
    agent.reset("reach")
    with pytest.raises(KeyError, match="privileged=True"):
        agent.act(None, info)
    loud = compenv.make("reach", obs_mode="state", privileged=True)
    _, info = loud.reset(seed=0)
    assert info["state"].shape == (39,)
    with pytest.raises(ValueError, match="privileged must be True or False"):
        compenv.make("reach", obs_mode="state", privileged="yes")
    quiet.close()
    loud.close()


def test_compsynth_latents_reach_only_the_planner():
    class Synth(Recording):
        def act(self, obs, info):
            self.keys |= set(info)
            return 0

    agent = Synth()
    report = compenv.evaluate(agent, "synthetic", tasks=["synth-012"], episodes=1, progress=False)
    assert "latent" not in agent.keys and "token_ids" in agent.keys and not report.stamp["privileged"]
    asked = Synth(privileged=True)
    assert compenv.evaluate(asked, "synthetic", tasks=["synth-012"], episodes=1, progress=False).stamp["privileged"]
    assert "latent" in asked.keys


def test_bad_arguments_fail_before_any_env_or_worker_starts(tiny_split, monkeypatch):
    def no_vec(*args, **kwargs):
        raise AssertionError("a vector env was started")

    monkeypatch.setattr(loop, "make_task_vec", no_vec)
    with pytest.raises(ValueError, match="episodes must be a positive int, got 1.5"):
        compenv.evaluate("random", tiny_split, episodes=1.5, progress=False)
    with pytest.raises(ValueError, match="num_envs must be a positive int"):
        compenv.evaluate("random", tiny_split, num_envs=0, progress=False)
    with pytest.raises(ValueError, match="size must be a positive int"):
        compenv.evaluate("random", tiny_split, vectorization_mode="async", size="abc", progress=False)
    with pytest.raises(ValueError, match="episodes must be a positive int"):
        compenv.evaluate_adaptation("random", tiny_split, episodes=0, progress=False)


def test_a_registered_id_refuses_another_task():
    import gymnasium as gym

    with pytest.raises(ValueError, match=r"CompMW/door-open-v0 is a registered task of its own; task='push'"):
        gym.make("CompMW/door-open-v0", task="push")
    env = gym.make("CompMW/door-open-v0", task="door-open", obs_mode="state")  # the same task: fine
    assert env.unwrapped.task.name == "door-open"
    env.close()


def test_a_novel_test_task_holds_one_novel_token(write_split):
    from compenv.tasks.splits import SplitError

    text = """
        name: two-novel
        family: metaworld
        train: [door-open, window-close]
        test:
          - {task: drawer-close, kind: novel, novel: {verb: close, object: drawer}}
        """
    with pytest.raises(SplitError, match=r"a novel task holds one novel token, this one names 2"):
        compenv.load_split(write_split(text, name="two.yaml"))
    one = text.replace("window-close", "door-close").replace(
        ", novel: {verb: close, object: drawer}", ", novel: {object: drawer}"
    )
    assert compenv.load_split(write_split(one, name="one.yaml")).kind("drawer-close") == "novel"


def test_metaworld_variations_reproduce_metaworlds_50_goals():
    import pickle

    import metaworld

    from compenv.envs.metaworld_env import METAWORLD_VARIATION_SEED, metaworld_variations

    spec = compenv.get_task("reach")
    mt1 = metaworld.MT1(spec.metaworld_name, seed=METAWORLD_VARIATION_SEED)
    raw = mt1.train_classes[spec.metaworld_name]()
    env = compenv.make("reach", obs_mode="state", variations="metaworld", privileged=True)
    vecs = metaworld_variations(spec.metaworld_name)
    assert vecs.shape[0] == 50 and len(np.unique(vecs, axis=0)) == 50
    for k in (0, 7, 49):
        assert np.array_equal(vecs[k], pickle.loads(mt1.train_tasks[k].data)["rand_vec"])
        raw.set_task(mt1.train_tasks[k])
        want, _ = raw.reset()
        obs, info = env.reset(seed=123, options={"variation": k})
        np.testing.assert_allclose(obs[-3:], want[-3:])  # Meta-World's goal of its k-th variation
        assert env.unwrapped.variation == k and info["variation"] == k
    # seeded resets pick among the 50, reproducibly; continuous variations are (almost surely) new goals
    goals = [env.reset(seed=s)[0][-3:] for s in range(30)]
    known = _goals(raw, mt1)
    assert all(any(np.allclose(g, k) for k in known) for g in goals)  # always one of Meta-World's 50
    with pytest.raises(ValueError, match="variation must be an int in"):
        env.reset(options={"variation": 50})
    with pytest.raises(ValueError, match='needs an env made with variations="metaworld"'):
        compenv.make("reach", obs_mode="state").reset(options={"variation": 0})
    env.close()
    raw.close()


def _goals(raw, mt1):
    out = []
    for task in mt1.train_tasks:
        raw.set_task(task)
        out.append(raw.reset()[0][-3:])
    return out


def test_evaluation_runs_episode_i_on_variation_i_mod_50(tiny_split):
    agent = Recording()
    report = compenv.evaluate(agent, tiny_split, episodes=2, progress=False, variations="metaworld", **STATE)
    assert report.stamp["env_kwargs"]["variations"] == "metaworld"
    assert "Meta-World's 50 pre-sampled" in report.table()
    asked = Recording(privileged=True)

    def act(obs, info):
        asked.keys |= {("variation", info["variation"])}
        return np.zeros(4, dtype=np.float32)

    asked.act = act
    compenv.evaluate(asked, tiny_split, episodes=2, progress=False, variations="metaworld", **STATE)
    assert {k for k in asked.keys if isinstance(k, tuple)} == {("variation", 0), ("variation", 1)}
