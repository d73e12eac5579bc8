"""Privileged information is opt-in: the true state (CompMW) and the true latent (CompSynth) reach
``info`` only with ``privileged=True``, which evaluate sets only for privileged agents, in every mode."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import compenv
from compenv.envs.vector import make_task_vec

PIXELS = {"size": 16}


def _infos(env, steps=3):
    _, info = env.reset(seed=0)
    infos = [info]
    for _ in range(steps):
        infos.append(env.step(env.action_space.sample())[4])
    return infos


def test_a_pixel_agents_info_lacks_the_true_state_unless_asked():
    for env in (compenv.make("door-open", **PIXELS), gym.make("CompMW/door-open-v0", **PIXELS)):
        for info in _infos(env):
            assert set(info) == {"success", "task", "verb", "object", "token_ids"}
            assert info["task"] == "door-open"  # the task's name and tokens are its instruction: kept
        env.close()
    env = compenv.make("door-open", privileged=True, **PIXELS)
    _, info = env.reset(seed=0)
    np.testing.assert_array_equal(info["state"], env.unwrapped.state)  # the true 39 floats, goal last
    assert info["state"].shape == (39,)
    np.testing.assert_array_equal(env.step(np.zeros(4, np.float32))[4]["state"], env.unwrapped.state)
    env.close()
    vec = make_task_vec(["door-open", "push"], obs_mode="state")
    _, info = vec.reset(seed=[0, 1])
    assert "state" not in info
    vec.close()


def test_compsynth_info_lacks_the_true_latent_unless_asked():
    env = compenv.make("synth-012")
    for info in _infos(env):
        assert set(info) == {"task", "token_ids", "step"}
    env = compenv.make("synth-012", privileged=True)
    _, info = env.reset(seed=0)
    np.testing.assert_array_equal(info["latent"], env.unwrapped.latent)
    _, _, _, _, info = env.step(1)
    np.testing.assert_array_equal(info["latent"], env.unwrapped.latent)
    assert info["latent"].shape == (6,)
    with pytest.raises(ValueError, match="privileged must be True or False, got 1"):
        compenv.make("synth-012", privileged=1)


class Peeker:
    """Fails as soon as its info holds the true state or latent; copyable, so it runs in workers too."""

    def __init__(self, privileged=False):
        self.privileged = privileged

    def clone(self):
        return Peeker(self.privileged)

    def reset(self, task):
        self.discrete = compenv.get_task(task).family == "synthetic"

    def act(self, obs, info):
        seen = {"state", "latent", "variation"} & set(info)
        if seen and not self.privileged:
            raise RuntimeError(f"an unprivileged agent saw {sorted(seen)}")
        if self.privileged and not seen:
            raise RuntimeError("a privileged agent got no true state")
        return 0 if self.discrete else np.zeros(4, np.float32)


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["sync", "async"])
def test_evaluate_gives_the_true_state_only_to_privileged_agents_in_every_mode(mode):
    kwargs = {"phase": "all", "episodes": 1, "progress": False, "vectorization_mode": mode, "num_envs": 2}
    pixels = compenv.evaluate(Peeker(), "wm3c", tasks=["push", "door-open"], **PIXELS, **kwargs)
    assert pixels.stamp["privileged"] is False and pixels.stamp["stepping"] == (
        "episodes" if mode == "async" else "lockstep"
    )
    asked = compenv.evaluate(Peeker(privileged=True), "wm3c", tasks=["push"], obs_mode="state", **kwargs)
    assert asked.stamp["privileged"] is True
    synth = compenv.evaluate(Peeker(), "synthetic", tasks=["synth-012", "synth-120"], **kwargs)
    assert synth.stamp["privileged"] is False
    # the check above can fail: an unprivileged agent given privileged=True by the caller sees the state
    with pytest.raises(RuntimeError, match="an unprivileged agent saw \\['state'\\]"):
        compenv.evaluate(Peeker(), "wm3c", tasks=["push"], obs_mode="state", privileged=True, **kwargs)
