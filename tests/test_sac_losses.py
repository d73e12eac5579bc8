"""Known answers for ``MultiTaskSAC.train``: one update on a fixed batch, recomputed here.

The reference below follows SAC's equations with copies of the networks taken before the update
(the actor's loss reads the critic after its step, as in SB3): TD target with the target critic's
minimum and the task's own temperature, critic loss, actor loss on the encoder's detached
features, per-task temperature loss, and the Polyak update of the target critic. Random draws
(the policy's samples) replay from the same torch seed; augmentation is off (``aug_pad=0``).
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.logger import configure
from torch.nn import functional as F

from agents.common import load_config
from agents.mtsac.config import PRESETS_FILE, MTSACConfig
from agents.mtsac.envs import make_train_env
from agents.mtsac.model import build_model
from agents.mtsac.replay import TaskReplaySamples
from agents.mtsac.sac import LOG_STD_MAX, LOG_STD_MIN

TASKS = ["reach", "push"]
N = 8


@pytest.fixture(scope="module")
def train_env():
    """The config and the (slow to build) Meta-World vector env, shared by the module's tests."""
    cfg = load_config(MTSACConfig, PRESETS_FILE, "tiny", ["size=16", "aug_pad=0", "gamma=0.9", "tau=0.3"])
    env = make_train_env(TASKS, cfg.size, cfg.action_repeat)
    yield cfg, env
    env.close()


@pytest.fixture
def sac(train_env):
    """A fresh model for each test, so that no test depends on which tests ran before it.

    (A model shared by the module fails ``test_one_update_matches_sacs_equations`` whenever another
    test updated it first: its actor's action distribution then holds tensors of the last update's
    graph, which ``copy.deepcopy`` refuses. mutmut runs a mutant's tests in any order, so every SAC
    mutant was "killed" by that error, or its clean run failed.)
    """
    cfg, env = train_env
    th.manual_seed(0)
    model = build_model(cfg, env, n_temperatures=len(TASKS), learning_starts=10**6)
    model.set_logger(configure(None, []))  # train() records to SB3's logger; learn() would set one
    return model


def _batch(model, seed=0):
    g = th.Generator().manual_seed(seed)
    space = model.observation_space
    c, h, w = space["pixels"].shape
    nvec = th.as_tensor(space["tokens"].nvec)

    def obs():
        tokens = (th.rand(N, len(nvec), generator=g) * nvec).long()
        return {"pixels": th.randint(0, 256, (N, c, h, w), generator=g, dtype=th.uint8), "tokens": tokens}

    return TaskReplaySamples(
        observations=obs(),
        actions=th.rand(N, 4, generator=g) * 2 - 1,
        next_observations=obs(),
        dones=th.tensor([0.0, 1.0] * (N // 2)).reshape(-1, 1),
        rewards=th.randn(N, 1, generator=g),
        task_indices=th.tensor([0, 1] * (N // 2)),
    )


def _policy_sample(actor, features):
    latent = actor.latent_pi(features)
    log_std = th.clamp(actor.log_std(latent), LOG_STD_MIN, LOG_STD_MAX)
    actions, log_prob = actor.action_dist.log_prob_from_params(actor.mu(latent), log_std)
    return actions, log_prob.reshape(-1, 1)


def _min_q(critic, features, actions):
    x = th.cat([features, actions], 1)
    return th.min(th.cat([q(x) for q in critic.q_networks], 1), 1, keepdim=True)[0]


def _update_once(model, data, seed):
    model.replay_buffer.sample = lambda batch_size, env=None: data
    th.manual_seed(seed)
    model.train(gradient_steps=1, batch_size=N)


def test_one_update_matches_sacs_equations(sac):
    model = sac
    with th.no_grad():
        model.log_ent_coef.copy_(th.log(th.tensor([0.05, 0.4])))  # two tasks, two temperatures
    data = _batch(model)
    critic0, target0, actor0 = (copy.deepcopy(m) for m in (model.critic, model.critic_target, model.actor))
    log_alpha0 = model.log_ent_coef.detach().clone()
    enc0 = {n: p.detach().clone() for n, p in model.critic.features_extractor.named_parameters()}
    _update_once(model, data, seed=123)

    th.manual_seed(123)
    alpha = th.exp(log_alpha0[data.task_indices]).reshape(-1, 1)
    features = critic0.extract_features(data.observations, critic0.features_extractor)
    with th.no_grad():
        next_features = critic0.extract_features(data.next_observations, critic0.features_extractor)
        next_actions, next_log_prob = _policy_sample(actor0, next_features)
        target_features = target0.extract_features(data.next_observations, target0.features_extractor)
        next_q = _min_q(target0, target_features, next_actions)
        target_q = data.rewards + (1 - data.dones) * 0.9 * (next_q - alpha * next_log_prob)
    current = [q(th.cat([features, data.actions], 1)) for q in critic0.q_networks]
    critic_loss = 0.5 * sum(F.mse_loss(q, target_q) for q in current)
    actions_pi, log_prob = _policy_sample(actor0, features.detach())
    actor_loss = (alpha * log_prob - _min_q(model.critic, features.detach(), actions_pi)).mean()
    alpha_loss = -(log_alpha0[data.task_indices].reshape(-1, 1) * (log_prob + model.target_entropy)).mean()

    got = model.last_losses
    assert got["train/critic"] == pytest.approx(critic_loss.item(), rel=1e-4)
    assert got["train/actor"] == pytest.approx(actor_loss.item(), rel=1e-4, abs=1e-6)
    assert got["train/alpha_loss"] == pytest.approx(alpha_loss.item(), rel=1e-4, abs=1e-6)
    assert got["train/q"] == pytest.approx(current[0].mean().item(), rel=1e-4, abs=1e-6)
    assert got["train/entropy"] == pytest.approx(-log_prob.mean().item(), rel=1e-4)

    # the encoder moved by the critic's gradient only: its Adam step from zero state has the sign of
    # that gradient, and the actor's loss added nothing to its .grad
    enc_grads = th.autograd.grad(critic_loss, list(critic0.features_extractor.parameters()))
    for (name, param), grad in zip(model.critic.features_extractor.named_parameters(), enc_grads, strict=True):
        torch_grad = param.grad
        assert torch_grad is not None
        th.testing.assert_close(torch_grad, grad, rtol=1e-4, atol=1e-7, msg=name)
        moved = param.detach() - enc0[name]
        big = grad.abs() > 1e-6
        assert th.all(th.sign(moved[big]) == -th.sign(grad[big])), name

    # each task's temperature follows its own samples: one Adam step of lr alpha_lr against its gradient
    per_task = [-(log_prob[data.task_indices == i] + model.target_entropy).sum().item() / N for i in range(2)]
    moved = (model.log_ent_coef.detach() - log_alpha0).tolist()
    for i in range(2):
        assert moved[i] == pytest.approx(-np.sign(per_task[i]) * model.alpha_lr, rel=0.01)

    # the target critic: Polyak averaging with tau after the first update
    for p_t, p_0, p in zip(
        model.critic_target.parameters(), target0.parameters(), model.critic.parameters(), strict=True
    ):
        th.testing.assert_close(p_t, 0.3 * p.detach() + 0.7 * p_0.detach(), rtol=1e-5, atol=1e-6)


def test_actor_reads_features_that_carry_no_gradient(sac, monkeypatch):
    """The actor's update gets the critic's features detached: no gradient path back to the encoder."""
    model = sac
    seen = []
    original = model._actor_from_features

    def recording(features):
        seen.append(features.requires_grad)
        return original(features)

    monkeypatch.setattr(model, "_actor_from_features", recording)
    _update_once(model, _batch(model, seed=1), seed=5)
    assert seen == [False, False]  # the TD target's next actions (no_grad) and the actor's update


def test_shared_temperature_indexes_every_sample_to_it(sac):
    model = sac  # a fresh model: switching it to one shared temperature affects this test only
    model.n_temperatures = 1
    model.log_ent_coef = th.full((1,), float(np.log(0.2))).requires_grad_()
    model.ent_coef_optimizer = th.optim.Adam([model.log_ent_coef], lr=model.alpha_lr)
    _update_once(model, _batch(model, seed=2), seed=7)
    assert np.isfinite(model.last_losses["train/critic"])
    assert model.log_ent_coef.shape == (1,) and float(model.log_ent_coef.detach()[0]) != pytest.approx(np.log(0.2))
