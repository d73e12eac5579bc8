"""WM3C's keys for DreamerV3's recipe: each does what the reference does, and is off by default."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
import torch
import yaml

import compenv
from agents.common import ConfigError
from agents.wm3c.config import ADDED_KEYS, WM3CConfig, load_wm3c_config
from agents.wm3c.loop import build_agent_parts
from agents.wm3c.returns import AdvantageNormalizer, ReturnNormalizer, lambda_returns
from agents.wm3c.world_model import State

FIELDS = ("deter", "stoch", "logits")
TINY = ["encoder=mlp", "eval_every=0", "log_every=50", "checkpoint_every=100"]


def _parts(overrides=(), n_tasks=1, task="button-press", **env_kwargs):
    cfg = load_wm3c_config("tiny", [*TINY, *overrides])
    env_kwargs = env_kwargs or ({"obs_mode": "state"} if task == "button-press" else {})
    env = compenv.make(task, **env_kwargs)
    try:
        return cfg, *build_agent_parts(cfg, env.observation_space, env.action_space, n_tasks, env.unwrapped.task.family)
    finally:
        env.close()


def _starts(model, n=6, seed=0):
    gen = torch.Generator().manual_seed(seed)
    state = model.initial(n)
    deter = torch.randn(state.deter.shape, generator=gen)
    idx = torch.randint(state.stoch.shape[-1], state.stoch.shape[:-1], generator=gen)
    stoch = torch.nn.functional.one_hot(idx, state.stoch.shape[-1]).float()
    return State(deter, stoch, state.logits.clone())


def test_every_recipe_key_defaults_to_the_behaviour_before_it():
    """Each default is the value in ADDED_KEYS: a config without the key (migrated) runs as it ran."""
    cfg = WM3CConfig()
    for key, value in ADDED_KEYS.items():
        assert cfg.flat()[key] == value, key


# ------------------------------------------------------------------ 1. the actor's gradient for Box actions
#: (task, actor_grad, the gradient used): Box and Discrete under auto, and a named gradient kept
GRADIENTS = [
    ("button-press", "auto", "dynamics"),
    ("synth-000", "auto", "reinforce"),
    ("button-press", "reinforce", "reinforce"),
]


@pytest.mark.parametrize("task, grad, want", GRADIENTS)
def test_actor_grad_auto_backpropagates_box_actions_and_reinforces_discrete_ones(monkeypatch, task, grad, want):
    _, model, behavior = _parts([f"actor_grad={grad}"], task=task)
    assert behavior.actor_grad == want
    seen = []
    imagine = behavior.imagine
    monkeypatch.setattr(behavior, "imagine", lambda *a, grad: seen.append(grad) or imagine(*a, grad=grad))
    start = _starts(model, 2 * 4)
    post = State(*(getattr(start, f).reshape(2, 4, *getattr(start, f).shape[1:]) for f in FIELDS))
    tokens = torch.zeros(2, len(model.token_offsets), dtype=torch.long)
    batch = {
        "task": torch.zeros(2, dtype=torch.long),
        "tokens": tokens,
        "cont": torch.ones(2, 4),
        "reward": torch.zeros(2, 4),
    }
    behavior.update(model, post, batch, behavior.make_optimizers())
    assert seen == [want == "dynamics"]  # imagination carries the actor's gradient with dynamics only


# ------------------------------------------------------------------ 2. rescaled actions, actor(sg(s))
def test_rescaled_actions_keep_the_clamps_value_and_a_gradient_beyond_the_bounds():
    _, _, behavior = _parts()
    a = torch.tensor([[-3.0, -0.5, 0.2, 2.0]], requires_grad=True)
    rescaled = behavior.actor.bound(a, "rescale")
    torch.testing.assert_close(rescaled, a.detach().clamp(-1, 1))  # the same action
    (grad,) = torch.autograd.grad(rescaled.sum(), a)
    torch.testing.assert_close(grad, torch.tensor([[1 / 3, 1.0, 1.0, 0.5]]))  # sg(1 / max(1, |a|))
    (grad,) = torch.autograd.grad(behavior.actor.bound(a, "clamp").sum(), a)
    assert torch.equal(grad, torch.tensor([[0.0, 1.0, 1.0, 0.0]]))  # the clamp's gradient dies outside
    with pytest.raises(ValueError, match="unknown action bound 'squash'; allowed: clamp, rescale"):
        behavior.actor.bound(a, "squash")


@pytest.mark.parametrize("bound", ["clamp", "rescale"])
def test_imagination_feeds_the_transition_the_bounded_action(monkeypatch, bound):
    _, model, behavior = _parts(["actor_grad=dynamics", f"action_bound={bound}"])
    seen = []
    step = model.img_step
    monkeypatch.setattr(model, "img_step", lambda s, a, ctx: seen.append(a) or step(s, a, ctx))
    task, tokens = torch.zeros(6, dtype=torch.long), torch.zeros(6, 2, dtype=torch.long)
    with torch.no_grad():
        behavior.actor.net[-1].bias[:4] = 3.0  # means near 1: many samples beyond it
    _, actions, _, _ = behavior.imagine(model, _starts(model), task, tokens, grad=True)
    beyond = actions.abs() > 1
    assert beyond.any()
    fed = torch.stack(seen)
    torch.testing.assert_close(fed, actions.clamp(-1, 1))
    grad = torch.autograd.grad(fed[beyond].sum(), behavior.actor.net[-1].bias, allow_unused=True)[0]
    assert (grad is not None and grad.abs().sum() > 0) == (bound == "rescale")


@pytest.mark.parametrize("detach", [False, True])
def test_the_actor_reads_stop_gradient_states_with_actor_detach_input(detach):
    """actor(sg(s)): a later action then depends on the start state only through nothing (its noise
    and the actor's weights), so no gradient reaches the start state through the actor's input."""
    _, model, behavior = _parts(["actor_grad=dynamics", f"actor_detach_input={str(detach).lower()}"])
    start = _starts(model)
    start.deter.requires_grad_(True)
    task, tokens = torch.zeros(6, dtype=torch.long), torch.zeros(6, 2, dtype=torch.long)
    _, actions, _, _ = behavior.imagine(model, start, task, tokens, grad=True)
    (grad,) = torch.autograd.grad(actions[1:].sum(), start.deter, allow_unused=True, retain_graph=True)
    moved = grad is not None and float(grad.abs().sum()) > 0
    assert moved != detach
    # the actor's own weights still learn from the actions' effect (the return through the dynamics)
    weights = torch.autograd.grad(actions.sum(), list(behavior.actor.parameters()), allow_unused=True)
    assert any(w is not None and float(w.abs().sum()) > 0 for w in weights)


# ------------------------------------------------------------------ 3. the critic on replayed returns
def test_the_replay_critic_targets_are_replayed_lambda_returns_bootstrapped_from_imagination():
    torch.manual_seed(0)
    cfg, model, behavior = _parts(["critic_replay=0.3", "imag_starts=0", "discount=0.9", "return_lambda=0.5"])
    with torch.no_grad():  # the critic's output layer starts at zero, where every target scores the same
        for p in behavior.critic.parameters():
            p.add_(0.3 * torch.randn(p.shape))
    b, t = 2, 3
    feat = torch.randn(b * t, behavior.feat_dim)
    boot = torch.tensor([1.0, 2.0, 3.0, -1.0, 4.0, 5.0])  # the imagined return from each replayed state
    slow = torch.tensor([0.5, 0.5, 0.5, 0.2, 0.2, 0.2])
    batch = {"reward": torch.tensor([[0.0, 1.0, 2.0], [0.0, 3.0, 7.0]]), "cont": torch.tensor([[1, 1, 1], [1, 1, 0.0]])}
    # by hand (discount 0.9, lambda 0.5): R_1 = r_2 + 0.9 c_2 boot_2; R_0 = r_1 + 0.9 c_1 (0.5 boot_1 + 0.5 R_1)
    r1 = torch.tensor([2.0 + 0.9 * 3.0, 7.0 + 0.0])
    r0 = torch.tensor([1.0 + 0.9 * (0.5 * 2.0 + 0.5 * r1[0]), 3.0 + 0.9 * (0.5 * 4.0 + 0.5 * r1[1])])
    target = torch.stack([r0, r1])  # (T-1, B)
    by_time = (batch["reward"].T, boot.reshape(b, t).T, batch["cont"].T)
    torch.testing.assert_close(lambda_returns(*by_time, 0.9, 0.5), target)
    logits = behavior.critic(feat.reshape(b, t, -1).transpose(0, 1)[:-1])
    expected = behavior.critic.loss(logits, target) + behavior.critic.loss(logits, slow.reshape(b, t).T[:-1])
    got = behavior._replay_critic_loss(behavior.critic(feat), boot, slow, batch["reward"], batch["cont"])
    torch.testing.assert_close(got, expected.mean())


def test_the_replay_critic_loss_enters_the_update_and_needs_every_start():
    def critic_loss(weight):
        torch.manual_seed(0)  # the same networks for every weight
        cfg, model, behavior = _parts([f"critic_replay={weight}", "imag_starts=0"])
        with torch.no_grad():
            for p in behavior.critic.parameters():
                p.add_(0.1 * torch.randn(p.shape))
        start = _starts(model, 2 * 4)
        post = State(*(getattr(start, f).reshape(2, 4, *getattr(start, f).shape[1:]) for f in FIELDS))
        batch = {
            "task": torch.zeros(2, dtype=torch.long),
            "tokens": torch.zeros(2, 2, dtype=torch.long),
            "cont": torch.ones(2, 4),
            "reward": torch.tensor([[0.0, 5.0, 0.0, 5.0], [0.0, 1.0, 2.0, 3.0]]),
        }
        torch.manual_seed(1)
        metrics = behavior.update(model, post, batch, behavior.make_optimizers())
        return metrics["behavior/critic_loss"]

    # the same imagination, one more (positive) loss term, scaled by the key
    base, once, twice = critic_loss(0.0), critic_loss(0.3), critic_loss(0.6)
    assert once > base
    assert twice - base == pytest.approx(2 * (once - base), rel=1e-4)
    with pytest.raises(ConfigError, match=r"critic_replay=0.3 bootstraps every replayed step .*imag_starts=10"):
        load_wm3c_config("tiny", ["critic_replay=0.3", "imag_starts=10"])


# ------------------------------------------------------------------ 6. a return normalizer per task
def test_per_task_return_normalizers_differ_by_task_and_the_shared_one_does_not():
    returns = torch.cat([torch.linspace(0, 100, 50), torch.linspace(0, 0.5, 50)]).reshape(1, 100).repeat(3, 1)
    task = torch.cat([torch.zeros(50), torch.ones(50)]).long()
    per_task = ReturnNormalizer(slots=3)
    scale = per_task.update(returns, task)
    assert scale.shape == (100,)
    big = torch.quantile(returns[:, :50].flatten(), torch.tensor([0.05, 0.95]))
    torch.testing.assert_close(scale[:50], (big[1] - big[0]).expand(50))  # task 0's own p95 - p5 (about 92)
    torch.testing.assert_close(scale[50:], torch.ones(50))  # 0.45, floored at 1
    shared = ReturnNormalizer()
    one = shared.update(returns)
    assert one.shape == () and float(one) > 80  # one scale for both, set by the large task


def test_a_task_row_beyond_the_normalizers_slots_grows_them():
    norm = ReturnNormalizer(slots=2)
    scale = norm.update(torch.arange(10.0).reshape(1, 10) * 5, torch.full((10,), 3))  # task 3: slot 4
    assert norm.lo.shape == (5,) and int(norm.count[4]) == 1 and int(norm.count[:4].sum()) == 0
    torch.testing.assert_close(scale, torch.full((10,), 45.0 * 0.9))
    with pytest.raises(ValueError, match="task ids must be >= -1"):
        norm.update(torch.zeros(1, 2), torch.tensor([-2, 0]))


def test_behavior_builds_one_normalizer_per_task_and_old_checkpoints_keep_the_shared_one():
    _, _, shared = _parts()
    assert shared.returns.lo.shape == ()  # the buffers of older checkpoints
    _, model, per_task = _parts(["return_norm=per_task"], n_tasks=2, task="synth-000")
    assert per_task.returns.lo.shape == (3,)
    start = _starts(model, 8)
    post = State(*(getattr(start, f).reshape(2, 4, *getattr(start, f).shape[1:]) for f in FIELDS))
    batch = {"task": torch.tensor([0, 1]), "tokens": torch.zeros(2, 3, dtype=torch.long), "cont": torch.ones(2, 4)}
    per_task.update(model, post, batch, per_task.make_optimizers())
    assert per_task.returns.count.tolist() == [0, 1, 1]


# ------------------------------------------------------------------ the advantages' mean and std (advnorm)
def test_advantage_normalizer_is_the_debiased_ema_of_mean_and_std():
    """dreamerv3 e3f0224 embodied/jax/utils.py Normalize(impl=meanstd, rate=0.01): EMAs from zero, divided
    by the EMA of ones, so that the first batch is normalized by its own mean and std."""
    norm = AdvantageNormalizer()
    first = torch.linspace(4.0, 6.0, 101)  # a lagging critic: every advantage positive
    out = norm(first)
    torch.testing.assert_close(out.mean(), torch.tensor(0.0), atol=1e-5, rtol=0)
    torch.testing.assert_close(out.std(unbiased=False), torch.tensor(1.0), atol=1e-4, rtol=0)
    second = torch.linspace(-1.0, 1.0, 101)
    out = norm(second)
    w1, w2 = 0.99 * 0.01, 0.01  # the two batches' weights in the EMAs; the EMA of ones is their sum
    mean = (w1 * first.mean() + w2 * second.mean()) / (w1 + w2)
    sqrs = (w1 * first.square().mean() + w2 * second.square().mean()) / (w1 + w2)
    torch.testing.assert_close(out, (second - mean) / torch.sqrt(sqrs - mean**2), atol=1e-5, rtol=1e-5)
    assert float(norm(torch.full((5,), 3.0)).abs().max()) < 1e6  # a constant batch: std floored, finite


def test_advantage_norm_updates_its_statistics_and_is_off_in_older_checkpoints():
    _, _, legacy = _parts()
    assert not any(k.startswith("advantages.") for k in legacy.state_dict())  # older checkpoints load
    cfg, model, behavior = _parts(["advantage_norm=meanstd"], n_tasks=2, task="synth-000")
    assert cfg.behavior.advantage_norm == "meanstd"
    start = _starts(model, 8)
    post = State(*(getattr(start, f).reshape(2, 4, *getattr(start, f).shape[1:]) for f in FIELDS))
    batch = {"task": torch.tensor([0, 1]), "tokens": torch.zeros(2, 3, dtype=torch.long), "cont": torch.ones(2, 4)}
    behavior.update(model, post, batch, behavior.make_optimizers())
    assert float(behavior.advantages.corr) == pytest.approx(0.01) and float(behavior.advantages.sqrs) > 0
    assert {"advantages.mean", "advantages.sqrs", "advantages.corr"} <= set(behavior.state_dict())
    with pytest.raises(ConfigError, match=r"advantage_norm: 'bogus' is not allowed; allowed: 'none', 'meanstd'"):
        load_wm3c_config("tiny", ["advantage_norm=bogus"])


# ------------------------------------------------------------------ 7. optimizers, initial state
def test_actor_and_critic_take_their_own_adam_eps_and_clip(monkeypatch):
    cfg, model, behavior = _parts(["behavior_eps=1e-5", "behavior_grad_clip=100"])
    opts = behavior.make_optimizers()
    assert {opts[k].param_groups[0]["eps"] for k in ("actor", "critic")} == {1e-5}
    assert model.make_optimizers()["model"].param_groups[0]["eps"] == cfg.optim.eps == 1e-8
    clips = []
    real = torch.nn.utils.clip_grad_norm_
    record = lambda p, max_norm: clips.append(max_norm) or real(p, max_norm)  # noqa: E731
    monkeypatch.setattr(torch.nn.utils, "clip_grad_norm_", record)
    start = _starts(model, 8)
    post = State(*(getattr(start, f).reshape(2, 4, *getattr(start, f).shape[1:]) for f in FIELDS))
    batch = {"task": torch.zeros(2, dtype=torch.long), "tokens": torch.zeros(2, 2, dtype=torch.long)}
    behavior.update(model, post, {**batch, "cont": torch.ones(2, 4)}, opts)
    assert clips == [100.0, 100.0]
    _, _, legacy = _parts()
    assert legacy.make_optimizers()["actor"].param_groups[0]["eps"] == 1e-8 and legacy.grad_clip == 1000.0
    with pytest.raises(ConfigError, match=r"behavior.behavior_eps must be > 0 \(or null"):
        load_wm3c_config("tiny", ["behavior_eps=0"])


def test_the_learned_initial_state_is_tanh_of_a_trained_vector_and_the_priors_mode():
    _, model, _ = _parts(["initial_state=learned"])
    with torch.no_grad():
        model.initial_deter.normal_()
    init = model.initial(3)
    torch.testing.assert_close(init.deter, torch.tanh(model.initial_deter).expand(3, -1, -1))
    hidden = torch.nn.functional.silu(model.prior_norm(model.prior_hidden(init.deter)))
    logits = model._logits(model.prior_out(hidden))
    mode = torch.nn.functional.one_hot(logits.argmax(-1), init.stoch.shape[-1]).to(init.stoch).expand_as(init.stoch)
    # one-hot codes at the prior's mode; straight-through (onehot + p - p.detach()) rounds in float32
    torch.testing.assert_close(init.stoch, mode, rtol=0.0, atol=1e-6)
    # it trains: the world-model loss reaches w through every sequence's first step
    obs = torch.randn(2, 3, 39)
    first = torch.tensor([[1.0, 0, 0], [1.0, 0, 1.0]])
    post, _ = model.observe(obs, torch.zeros(2, 3, 4), first, torch.zeros(2, 2, dtype=torch.long))
    (grad,) = torch.autograd.grad(post.deter.sum(), model.initial_deter)
    assert float(grad.abs().sum()) > 0
    # a reset replaces only the rows that start an episode
    state = _starts(model, 3)
    reset = model.reset_state(state, torch.tensor([0.0, 1.0, 0.0]))
    assert torch.equal(reset.deter[0], state.deter[0]) and torch.equal(reset.deter[2], state.deter[2])
    torch.testing.assert_close(reset.deter[1], init.deter[1])
    _, zeros, _ = _parts()
    assert not hasattr(zeros, "initial_deter")  # older checkpoints have no such parameter
    assert float(zeros.initial(2).deter.abs().sum()) == 0.0
    reset = zeros.reset_state(state, torch.tensor([0.0, 1.0, 0.0]))
    assert float(reset.deter[1].abs().sum()) == 0.0 and torch.equal(reset.deter[0], state.deter[0])


# ------------------------------------------------------------------ 4. sampled or greedy evaluation, a run
@pytest.mark.slow
def test_a_run_with_the_reference_recipe_trains_and_its_reports_say_it_samples(tmp_path):
    out = tmp_path / "run"
    sets = [
        "--set", "eval_every=60", "--set", "initial_state=learned", "--set", "critic_replay=0.3",
        "--set", "imag_starts=0", "--set", "return_norm=per_task", "--set", "behavior_eps=1e-5",
        "--set", "behavior_grad_clip=100", "--set", "seed=2",
    ]  # fmt: skip
    sets += sum((["--set", o] for o in TINY if not o.startswith("eval_every")), [])
    args = ["train", "--split", "synthetic", "--tasks", "synth-000,synth-111", "--preset", "tiny", "--steps", "120",
            "--policy", "sample", *sets, "--out", str(out), "--no-progress"]  # fmt: skip
    done = subprocess.run(
        [sys.executable, "-m", "agents.wm3c.cli", *args],
        capture_output=True,
        text=True,
        timeout=600,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    assert done.returncode == 0, done.stderr
    assert yaml.safe_load((out / "config.yaml").read_text())["run"]["eval_policy"] == "sample"
    assert "--policy" in json.loads((out / "run.json").read_text())["command"]  # and the command line says so
    reports = sorted((out / "evals").glob("*-train.json"))
    assert reports
    stamp = compenv.Report.from_json(reports[-1]).stamp["agent"]
    assert stamp.endswith(", policy=sample)") and "initial_state=learned" in stamp and "return_norm=per_task" in stamp
    from agents.wm3c.agent import load_agent

    assert not load_agent(out).deterministic  # the run's own setting
    greedy = load_agent(f"{out}?policy=mode")
    assert greedy.deterministic and "policy=" not in greedy.describe()  # greedy, unstamped
    assert "policy=sample" in load_agent(f"{out}?stochastic").describe()
    with pytest.raises(ValueError, match="option 'policy=argmax'.*allowed: full, mean, policy=sample"):
        load_agent(f"{out}?policy=argmax")


def test_with_dynamics_the_actors_gradient_never_reaches_the_critic():
    """The return scale changes the actor's loss only: the critic's gradient is the same under two scales
    (it would not be if the actor's loss backpropagated into the critic through the values)."""

    def grads(scale_hi):
        torch.manual_seed(0)
        cfg, model, behavior = _parts(["actor_grad=dynamics", "behavior_grad_clip=1e9"])
        with torch.no_grad():  # the heads' output layers start at zero, where no return has a gradient
            for p in [*model.reward_head.parameters(), *behavior.critic.parameters()]:
                p.add_(0.3 * torch.randn(p.shape))
        if scale_hi is not None:  # a normalizer that has already seen returns spanning [0, scale_hi]
            behavior.returns.hi.fill_(scale_hi)
            behavior.returns.count.fill_(1)
        start = _starts(model, 2 * 4)
        post = State(*(getattr(start, f).reshape(2, 4, *getattr(start, f).shape[1:]) for f in FIELDS))
        batch = {
            "task": torch.zeros(2, dtype=torch.long),
            "tokens": torch.zeros(2, 2, dtype=torch.long),
            "cont": torch.ones(2, 4),
            "reward": torch.rand(2, 4),
        }
        torch.manual_seed(1)
        behavior.update(model, post, batch, behavior.make_optimizers())
        return [[p.grad.clone() for p in m.parameters()] for m in (behavior.actor, behavior.critic)]

    (actor_a, critic_a), (actor_b, critic_b) = grads(None), grads(1000.0)
    assert any(not torch.allclose(a, b, rtol=1e-3, atol=1e-7) for a, b in zip(actor_a, actor_b, strict=True))
    for a, b in zip(critic_a, critic_b, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-7)
