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
    """One ``train`` step on ``data``; returns the batch sizes the update asked the replay for."""
    asked = []

    def sample(batch_size, env=None):
        asked.append(batch_size)
        return data

    model.replay_buffer.sample = sample
    th.manual_seed(seed)
    model.train(gradient_steps=1, batch_size=N)
    return asked


def test_one_update_matches_sacs_equations(sac):
    model = sac
    with th.no_grad():
        model.log_ent_coef.copy_(th.log(th.tensor([0.05, 0.4])))  # two tasks, two temperatures
    data = _batch(model)
    critic0, target0, actor0 = (copy.deepcopy(m) for m in (model.critic, model.critic_target, model.actor))
    log_alpha0 = model.log_ent_coef.detach().clone()
    enc0 = {n: p.detach().clone() for n, p in model.critic.features_extractor.named_parameters()}
    assert _update_once(model, data, seed=123) == [N]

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


def test_actor_clamps_log_std_to_sb3s_bounds(sac):
    """``_actor_from_features`` by hand: log std clamped to [-20, 2], a tanh-squashed Gaussian sample
    and its log-probability with the squash correction (SB3's epsilon 1e-6).

    The actor's log-std layer is set to give 5, -30, 0.5 and -1: the first two lie beyond the bounds,
    so a bound dropped or changed gives another std, hence other actions and log-probabilities.
    """
    model = sac
    actor = model.actor
    with th.no_grad():
        actor.log_std.weight.zero_()
        actor.log_std.bias.copy_(th.tensor([5.0, -30.0, 0.5, -1.0]))
    features = th.randn(N, actor.latent_pi[0].in_features, generator=th.Generator().manual_seed(3))
    th.manual_seed(11)
    actions, log_prob = model._actor_from_features(features)

    with th.no_grad():
        mean = actor.mu(actor.latent_pi(features))
    std = th.exp(th.tensor([2.0, -20.0, 0.5, -1.0])).expand(N, 4)
    th.manual_seed(11)
    gaussian = th.distributions.Normal(mean, std).rsample()
    expected = th.tanh(gaussian)
    expected_log_prob = th.distributions.Normal(mean, std).log_prob(gaussian).sum(1) - th.log(
        1 - expected**2 + 1e-6
    ).sum(1)
    assert actions.shape == (N, 4) and log_prob.shape == (N, 1)
    th.testing.assert_close(actions.detach(), expected, rtol=1e-5, atol=1e-6)
    th.testing.assert_close(log_prob.detach(), expected_log_prob.reshape(-1, 1), rtol=1e-5, atol=1e-4)


def _fill_replay(model, transitions):
    """Add transitions (drawn from the spaces, one per task per env step) to the model's replay."""
    n, space = model.n_envs, model.observation_space
    space.seed(0)
    model.action_space.seed(0)
    for _ in range(transitions):
        obs, next_obs = ({k: np.stack([space[k].sample() for _ in range(n)]) for k in space} for _ in range(2))
        actions = np.stack([model.action_space.sample() for _ in range(n)])
        model.replay_buffer.add(obs, next_obs, actions, np.zeros(n), np.zeros(n), [{} for _ in range(n)])


def test_no_update_until_the_replay_holds_replay_warmup_transitions_over_all_tasks(sac):
    """``replay_warmup`` counts transitions summed over the tasks: 3 env steps of 2 tasks hold 6."""
    model = sac
    _fill_replay(model, 3)
    assert model.replay_buffer.size() == 3 and model.n_envs == 2
    critic0 = copy.deepcopy(model.critic.state_dict())
    model.replay_warmup = 7
    _update_once(model, _batch(model), seed=1)
    assert model.last_losses == {} and model._n_updates == 0  # 6 < 7: still refilling
    for name, value in model.critic.state_dict().items():
        th.testing.assert_close(value, critic0[name], msg=name)
    model.replay_warmup = 6
    _update_once(model, _batch(model), seed=1)
    assert model._n_updates == 1 and set(model.last_losses) == {
        "train/actor",
        "train/critic",
        "train/alpha_loss",
        "train/q",
        "train/entropy",
    }


def test_target_critic_follows_after_every_update_and_updates_are_counted(sac):
    """With ``target_update_interval`` 1 the Polyak step follows every update, the second included;
    with 2, every other one. ``_n_updates`` counts the updates and is logged as train/n_updates."""
    model = sac
    _update_once(model, _batch(model, seed=0), seed=1)
    target1 = copy.deepcopy(model.critic_target)
    _update_once(model, _batch(model, seed=3), seed=2)
    assert model._n_updates == 2
    assert model.logger.name_to_value["train/n_updates"] == 2
    assert model.logger.name_to_excluded["train/n_updates"] == ("tensorboard",)
    pairs = zip(model.critic_target.parameters(), target1.parameters(), model.critic.parameters(), strict=True)
    for p_t, p_1, p in pairs:
        th.testing.assert_close(p_t, 0.3 * p.detach() + 0.7 * p_1.detach(), rtol=1e-5, atol=1e-6)

    model.target_update_interval = 2  # update 2 moves the target, update 3 leaves it
    _update_once(model, _batch(model, seed=4), seed=3)
    target3 = copy.deepcopy(model.critic_target)
    _update_once(model, _batch(model, seed=5), seed=4)
    assert model._n_updates == 4
    for p_t, p_3 in zip(model.critic_target.parameters(), target3.parameters(), strict=True):
        th.testing.assert_close(p_t, p_3, rtol=0, atol=0)
