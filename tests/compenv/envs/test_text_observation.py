"""``include_text=True``: the task's description in a Gymnasium ``Text`` space, for language-conditioned agents."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import compenv
from compenv.envs.metaworld_env import text_space
from compenv.eval.stamp import resolved_env_kwargs


def test_the_description_is_observed_in_a_text_space(make_env):
    env = make_env("door-open", obs_mode="state", include_text=True)
    assert isinstance(env.observation_space["text"], gym.spaces.Text)
    obs, _ = env.reset(seed=0)
    assert obs["text"] == compenv.get_task("door-open").description and obs["state"].shape == (39,)
    assert env.observation_space.contains(obs)
    obs, *_ = env.step(np.zeros(4, dtype=np.float32))
    assert obs["text"] == compenv.get_task("door-open").description
    check_env(env.unwrapped, skip_render_check=True)
    for task in compenv.tasks(family="metaworld"):  # one space holds every task's description
        assert text_space().contains(task.description), task.name
    with pytest.raises(ValueError, match="include_text"):
        compenv.make("door-open", obs_mode="state", include_text="yes")


def test_agents_read_each_tasks_text_and_only_a_set_text_is_stamped(tiny_split):
    seen = set()

    def agent(obs, info):
        seen.add(obs["text"])
        return np.zeros(4)

    report = compenv.evaluate(agent, tiny_split, phase="train", episodes=1, progress=False, obs_mode="state",
                              include_text=True)  # fmt: skip
    assert seen == {compenv.get_task(t).description for t in ("door-close", "window-open")}
    assert report.stamp["env_kwargs"]["include_text"] is True
    assert "include_text" not in resolved_env_kwargs({"obs_mode": "state"})  # reports written before it still merge


def test_the_stamp_records_the_envs_keyword_only_settings():
    """CompMWEnv's settings past ``camera`` are keyword-only: the stamp still records each at its default,
    and CompSynth's keyword-only ``include_tokens`` too."""
    settings = resolved_env_kwargs({}, "metaworld")
    assert settings["action_repeat"] == 2 and settings["variations"] == "continuous"
    assert settings["render_quality"] == "fast" and settings["include_tokens"] is False
    assert resolved_env_kwargs({}, "synthetic")["include_tokens"] is False
