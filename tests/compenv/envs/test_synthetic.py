"""CompSynth: the catalog family, its split, the process, the env and the batch generator."""

from __future__ import annotations

import json
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import compenv
from compenv import synthetic as S
from compenv.tasks.catalog import get_family
from compenv.tasks.splits import load_split


def _by_hand(task, seed, actions, **env_kwargs):
    """One episode stepped through ``gymnasium.make`` with the given actions."""
    env = gym.make(f"CompSynth/{task}-v0", privileged=True, **env_kwargs)
    obs, info = env.reset(seed=int(seed))
    observations, latents, rewards, truncations = [obs], [info["latent"]], [], []
    for action in actions:
        obs, reward, terminated, truncated, info = env.step(int(action))
        assert not terminated
        observations.append(obs)
        latents.append(info["latent"])
        rewards.append(reward)
        truncations.append(truncated)
    env.close()
    return np.array(observations), np.array(latents), np.array(rewards, dtype=np.float32), truncations


# ------------------------------------------------------------------------------------ catalog, split
def test_family_lists_all_27_token_combinations():
    fam = get_family("synthetic")
    assert fam.env_namespace == "CompSynth"
    assert dict(fam.components) == {c: ("0", "1", "2") for c in ("l1", "l2", "l3")}
    assert len(fam.tasks) == 27
    combos = {tuple(int(v) for v in spec.tokens.values()) for spec in fam.tasks.values()}
    assert len(combos) == 27
    for spec in fam.tasks.values():
        values = tuple(int(spec.tokens[c]) for c in S.LANGUAGE_COMPONENTS)
        assert spec.name == S.task_name(values) and spec.token_ids == values
        assert spec.env_id == f"CompSynth/{spec.name}-v0" and spec.description.endswith(".")
    assert compenv.get_task("CompSynth/synth-012-v0").tokens == {"l1": "0", "l2": "1", "l3": "2"}
    with pytest.raises(ValueError, match=r"3 ints in \[0, 3\)"):
        S.task_name((0, 1, 3))


def test_split_has_24_train_and_3_recombinations_of_seen_tokens():
    split = load_split("synthetic")
    assert split.family == "synthetic"
    assert len(split.train) == 24 and len(split.test) == 3
    assert {split.kind(t) for t in split.test} == {"recombination"}
    seen = {c: {compenv.get_task(t).tokens[c] for t in split.train} for c in S.LANGUAGE_COMPONENTS}
    for task in split.test:
        for c, tok in compenv.get_task(task).tokens.items():
            assert tok in seen[c], (task, c)
    assert "synthetic" in compenv.available_splits()
    assert "synthetic_tasks" not in compenv.available_splits()  # the catalog is not a split


def test_registered_with_a_string_entry_point_and_serializable_kwargs():
    env_spec = gym.spec("CompSynth/synth-012-v0")
    assert env_spec.entry_point == compenv.ENTRY_POINTS["synthetic"] == "compenv.synthetic:CompSynthEnv"
    assert env_spec.kwargs == {"task": "synth-012"}
    assert gym.envs.registration.EnvSpec.from_json(env_spec.to_json()) == env_spec


# ------------------------------------------------------------------------------------ environment
@pytest.mark.parametrize("kwargs", [{}, {"include_tokens": True, "length": 7}])
def test_check_env_passes_without_warnings(kwargs):
    env = gym.make("CompSynth/synth-120-v0", **kwargs)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)
    env.close()


def test_env_exposes_the_true_latent_and_its_components():
    env = gym.make("CompSynth/synth-201-v0", include_tokens=True, privileged=True).unwrapped
    assert env.action_space == gym.spaces.Discrete(3)
    obs, info = env.reset(seed=3)
    assert obs["observation"].shape == (6,) and obs["observation"].dtype == np.float32
    assert list(obs["tokens"]) == [2, 0, 1] and list(info["token_ids"]) == [2, 0, 1]
    assert info["latent"].shape == (6,) and info["task"] == "synth-201"
    assert env.component_slices == {"c1": slice(0, 2), "c2": slice(2, 4), "c3": slice(4, 6)}
    blocks = S.latent_blocks(info["latent"])
    assert np.array_equal(np.concatenate([blocks[c] for c in S.COMPONENTS]), info["latent"])
    # the observation is g(s_t) up to the small observation noise
    clean, _ = env.process.emit(info["latent"][None])
    assert np.abs(obs["observation"] - clean[0]).max() < 6 * env.process.config.obs_noise_std
    for t in range(S.DEFAULT_LENGTH):
        _, reward, terminated, truncated, info = env.step(t % 3)
        assert -1.1 < reward < 1.1 and not terminated and truncated == (t == S.DEFAULT_LENGTH - 1)
    with pytest.raises(gym.error.ResetNeeded, match="after 50 steps"):
        env.step(0)
    with pytest.raises(ValueError, match=r"action must be an int in \[0, 3\)"):
        env.reset()
        env.step(3)


def test_env_rejects_bad_arguments():
    with pytest.raises(ValueError, match="belongs to family 'metaworld'"):
        S.CompSynthEnv("door-open")
    with pytest.raises(ValueError, match="length must be a positive int"):
        S.CompSynthEnv("synth-000", length=0)
    with pytest.raises(ValueError, match=r"unknown SynthConfig keys \['noise'\]; allowed: .*noise_std"):
        S.CompSynthEnv("synth-000", process_config={"noise": 1.0})
    with pytest.raises(ValueError, match=r"persistence must be a number \[0, 1\), got 1.5"):
        S.SynthConfig(persistence=1.5)
    with pytest.raises(ValueError, match="one size per language component"):
        S.SynthConfig(embedding_dims=(2, 3))


# ------------------------------------------------------------------------------------ the process
def test_tokens_control_only_their_own_component():
    process = S.get_process()
    rng = np.random.default_rng(0)
    latents, actions = rng.normal(size=(50, 6)), rng.integers(3, size=50)
    base = np.zeros((50, 3), dtype=np.int64)
    mean = process.transition_mean(latents, actions, base)
    for i, comp in enumerate(S.COMPONENTS):
        changed = base.copy()
        changed[:, i] = 2
        diff = np.abs(process.transition_mean(latents, actions, changed) - mean)
        for other, sl in S.COMPONENT_SLICES.items():
            if other == comp:
                assert diff[:, sl].min() > 0  # l_i moves c_i ...
            else:
                assert diff[:, sl].max() == 0  # ... and nothing else
    assert process.config.embedding_dims == (2, 3, 4)  # one embedding layer per component, of different sizes
    assert [c.embedding.shape for c in process.components] == [(3, 2), (3, 3), (3, 4)]


def test_action_binding_zero_is_the_process_without_it():
    # transition means of the control process (process_seed 2, action_strength 2.0) computed by the
    # the process without action_binding: the setting's default changes nothing
    process = S.SynthProcess(2, {"action_strength": 2.0})
    latents = np.array([[0.5, -1.0, 0.2, 0.0, 1.5, -0.3], [-0.7, 0.1, 0.9, -1.2, 0.4, 0.8]])
    mean = process.transition_mean(latents, np.array([2, 0]), np.array([[0, 1, 2], [2, 2, 1]]))
    before = [
        [1.107401906371, -1.17209163507, -0.510957827316, 0.361247293816, 2.250068866663, 0.015109154806],
        [-2.513198561604, 0.482189676149, 1.011727611164, -2.479733691812, -0.456968182738, -1.187255004252],
    ]
    # the hidden layer runs in float32 (unit roundoff u = 6e-8): the worst-case rounding of its two dot
    # products, 7 u (|s| |W_s| + |offset|) and 32 u |W_out| summed over terms of size ~5, is ~2e-5;
    # kernels of other CPUs differ by ~1e-7, and an action_binding of 0.01 would move these means by 0.2
    np.testing.assert_allclose(mean, before, rtol=0, atol=2e-5)


def test_action_binding_mixes_shared_and_per_token_action_weights():
    shared = S.SynthProcess(5, {"action_strength": 2.0})
    bound = S.SynthProcess(5, {"action_strength": 2.0, "action_binding": 1.0})
    half = S.SynthProcess(5, {"action_strength": 2.0, "action_binding": 0.25})
    for c0, c1, cb in zip(shared.components, bound.components, half.components, strict=True):
        assert c0.w_action.shape == c1.w_action.shape == (3, 32, 3)
        np.testing.assert_array_equal(c0.w_action[0], c0.w_action[2])  # one set of weights for every token value
        assert np.abs(c1.w_action[0] - c1.w_action[1]).min() > 0  # a set of its own per token value
        # b = 0.25: sqrt(0.75) of the shared draw plus sqrt(0.25) of the own draws
        np.testing.assert_allclose(cb.w_action, np.sqrt(0.75) * c0.w_action + 0.5 * c1.w_action, atol=1e-12)
        np.testing.assert_array_equal(c1.w_state, c0.w_state)  # every other draw is unchanged
        np.testing.assert_array_equal(c1.token_bias, c0.token_bias)
    np.testing.assert_array_equal(bound.reward_weight, shared.reward_weight)
    with pytest.raises(ValueError, match=r"action_binding must be a number in \[0, 1\], got 1.5"):
        S.SynthConfig(action_binding=1.5)


def test_with_bound_actions_the_best_constant_action_depends_on_the_task():
    # the control variant of docs/agent-results.md: no single action is good everywhere, so a policy
    # has to read the task; without the binding, one action is best on most tasks
    def best_constant_actions(binding):
        env_kwargs = {"process_seed": 5, "process_config": {"action_strength": 2.0, "action_binding": binding}}
        returns = [
            [
                v["mean_return"]
                for v in compenv.evaluate(
                    lambda obs, info, a=a: a,
                    "synthetic",
                    phase="all",
                    episodes=2,
                    seed=1000,
                    progress=False,
                    **env_kwargs,
                )
                .per_task()
                .values()
            ]
            for a in range(3)
        ]
        return np.bincount(np.argmax(returns, axis=0), minlength=3)

    assert best_constant_actions(0.8).min() >= 4  # each action is the best on several of the 27 tasks (5, 16, 6)
    assert best_constant_actions(0.0).max() == 27  # one action is the best everywhere


def test_emission_is_well_conditioned_and_invertible():
    process = S.get_process()
    assert max(process.weight_condition_numbers) <= process.config.max_condition
    latents = S.rollouts(episodes=27, length=20, seed=1).latents.reshape(-1, 6)
    bound = np.prod(process.weight_condition_numbers) / process.config.leaky_slope**process.config.mixing_layers
    assert 1 < process.mixing_condition(latents) <= bound
    clean, _ = process.emit(latents)
    # float64 through g and its inverse (condition product ~40): 3e-14 on every simulated CPU kernel
    assert np.abs(process.invert_observation(clean) - latents).max() < 1e-9
    assert S.SynthProcess(0).weight_condition_numbers == process.weight_condition_numbers  # one seed, one world
    assert S.SynthProcess(1).weight_condition_numbers != process.weight_condition_numbers


def test_assumption5_holds_for_the_default_process_and_fails_without_token_effect():
    check = S.check_assumption5(points=500)
    assert check.passed and check.min_singular_value > 0.5, str(check)
    assert set(check.min_singular_values) == set(S.COMPONENTS)
    degenerate = S.SynthProcess(0, {"token_strength": 0.0, "token_shift": 0.0})
    failed = S.check_assumption5(degenerate, points=500)
    assert not failed.passed and failed.min_singular_value < 1e-9
    assert "FAILED" in str(failed)
    # a weak token effect is measured as weak, not rounded to pass or fail
    weak = S.check_assumption5(S.SynthProcess(0, {"token_strength": 0.0, "token_shift": 0.01}), points=500)
    assert 0 < weak.min_singular_value < check.min_singular_value / 10


# ------------------------------------------------------------------------------------ rollouts
def test_rollouts_shapes_and_determinism():
    a = S.rollouts("synthetic", "train", episodes=30, length=12, seed=5)
    b = S.rollouts("synthetic", "train", episodes=30, length=12, seed=5)
    c = S.rollouts("synthetic", "train", episodes=30, length=12, seed=6)
    assert a.observations.shape == (30, 13, 6) and a.observations.dtype == np.float32
    assert a.latents.shape == (30, 13, 6) and a.actions.shape == (30, 12) and a.rewards.shape == (30, 12)
    assert a.token_ids.shape == (30, 3) and len(a) == 30
    train = load_split("synthetic").train
    assert a.tasks == tuple(train[e % 24] for e in range(30))
    assert [tuple(t) for t in a.token_ids] == [compenv.get_task(t).token_ids for t in a.tasks]
    for field in ("observations", "actions", "rewards", "latents", "episode_seeds"):
        assert np.array_equal(getattr(a, field), getattr(b, field)), field
    assert not np.array_equal(a.latents, c.latents)
    assert set(np.unique(a.actions)) == {0, 1, 2}
    assert a.blocks()["c2"].shape == (30 * 13, 2)
    test = S.rollouts("synthetic", "test", episodes=6, length=3)
    assert test.tasks == ("synth-012", "synth-120", "synth-201") * 2


def test_rollouts_equal_stepping_the_env_by_hand():
    # equal up to single-precision rounding: the transition's hidden layer runs in float32, and
    # BLAS sums a batch of one and a batch of nine in different orders (a different seed or action
    # would differ by the noise itself, ~0.5)
    batch = S.rollouts("synthetic", "test", episodes=9, length=S.DEFAULT_LENGTH, seed=2)
    for e in (0, 4, 8):
        obs, latents, rewards, truncations = _by_hand(batch.tasks[e], batch.episode_seeds[e], batch.actions[e])
        np.testing.assert_allclose(latents, batch.latents[e], rtol=0, atol=1e-5)
        np.testing.assert_allclose(obs, batch.observations[e], rtol=0, atol=1e-4)
        np.testing.assert_allclose(rewards, batch.rewards[e], rtol=0, atol=1e-4)
        assert truncations[-1] and not any(truncations[:-1])
    other = S.rollouts("synthetic", "test", episodes=9, length=S.DEFAULT_LENGTH, seed=3)
    assert np.abs(other.latents[:, 1:] - batch.latents[:, 1:]).mean() > 0.1


def test_rollouts_with_a_policy_and_a_non_default_process():
    def policy(observations):
        return (observations[:, 0] > 0).astype(np.int64) * 2  # actions 0 or 2 from the observation

    config = {"noise_std": 0.2, "burn_in": 3}
    batch = S.rollouts("synthetic", None, episodes=4, length=15, policy=policy, seed=1, process_config=config)
    assert set(np.unique(batch.actions)) <= {0, 2}
    assert np.array_equal(batch.actions[:, 0], policy(batch.observations[:, 0]))
    _, latents, _, _ = _by_hand(
        batch.tasks[3], batch.episode_seeds[3], batch.actions[3], length=15, process_config=config
    )
    np.testing.assert_allclose(latents, batch.latents[3], rtol=0, atol=1e-5)
    json.dumps(config)  # the env kwargs stay JSON-serializable


def test_rollouts_reject_bad_arguments():
    with pytest.raises(ValueError, match="rollouts need a 'synthetic' split"):
        S.rollouts("wm3c", "train", episodes=2)
    with pytest.raises(ValueError, match="unknown phase 'val'; allowed: train, test, None"):
        S.rollouts(phase="val")
    with pytest.raises(ValueError, match="unknown policy 'expert'; allowed: random"):
        S.rollouts(episodes=2, policy="expert")
    with pytest.raises(ValueError, match="episodes must be a positive int"):
        S.rollouts(episodes=0)
    with pytest.raises(ValueError, match="policy must return 3 int actions"):
        S.rollouts(episodes=3, length=2, policy=lambda obs: np.zeros(3))
