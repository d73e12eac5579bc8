"""policy=plan: the world model's search at decision time (agents/wm3c/planning.py)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

import compenv
from agents.wm3c import planning
from agents.wm3c.acting import PolicyState
from agents.wm3c.behavior import lambda_returns
from agents.wm3c.config import load_wm3c_config
from agents.wm3c.loop import build_agent_parts
from agents.wm3c.planning import Planner, PlanSettings, sequence_returns
from agents.wm3c.world_model import State


def _parts(task="synth-000", n_tasks=2, **env_kwargs):
    torch.manual_seed(0)
    cfg = load_wm3c_config("tiny", ["encoder=mlp"])
    env = compenv.make(task, **env_kwargs)
    try:
        model, behavior = build_agent_parts(
            cfg, env.observation_space, env.action_space, n_tasks, env.unwrapped.task.family
        )
    finally:
        env.close()
    # the heads start at zero output (DreamerV3's init): random weights give rewards, continuations
    # and values that differ between states and actions
    with torch.no_grad():
        for head in (model.reward_head, model.cont_head, behavior.critic):
            for p in head.parameters():
                p.normal_(0.0, 0.3)
    return model.eval(), behavior


def _posterior(model, n, seed=1):
    """Posteriors of ``n`` envs after two random observations (so that they differ)."""
    gen = torch.Generator().manual_seed(seed)
    state, action, first = model.initial(n), torch.zeros(n, model.action_dim), torch.ones(n)
    m = len(model.token_offsets)  # tokens per task
    task, tokens = torch.arange(n) % model.n_tasks, torch.randint(0, 2, (n, m), generator=gen)
    ctx = model.context(tokens, n)
    with torch.no_grad():
        for _ in range(2):
            embed = model.post_embed(model.embed(torch.randn(n, *model.obs_shape, generator=gen)))
            state, _ = model.observe_step(state, action, first, embed, ctx)
            first = torch.zeros(n)
    return state, task, tokens


def _one(state: State, i: int) -> State:
    return State(state.deter[i : i + 1], state.stoch[i : i + 1], state.logits[i : i + 1])


def _repeat(state: State, i: int, times: int) -> State:
    """Env ``i``'s state, ``times`` copies."""
    one = _one(state, i)
    return State(*(t.expand(times, *t.shape[1:]) for t in (one.deter, one.stoch, one.logits)))


@torch.no_grad()
def test_a_sequences_score_is_the_lambda_one_return_of_its_imagined_rollout():
    """G (rewards weighted by the discounted continuation, then the critic's value) is what
    lambda_returns gives with lambda = 1 on the same rollout, computed here one step at a time."""
    model, behavior = _parts()
    start, task, tokens = _posterior(model, 5)
    h = 3
    actions = torch.nn.functional.one_hot(torch.randint(0, 3, (h, 5)), 3).float()
    ctx, state = model.context(tokens, 5), start
    rewards, conts = [torch.zeros(5)], [torch.ones(5)]
    for k in range(h):
        state = model.img_step(state, actions[k], ctx, sample=False)
        out = model.decode(state, task, tokens)
        rewards.append(out["reward"])
        conts.append(out["cont"])
    feat, _ = model.features(state, task, tokens, heads=("reward",), penalties=False)
    last_value = behavior.critic.mean(behavior.critic(feat["reward"]))
    values = torch.zeros(h + 1, 5)
    values[-1] = last_value
    discount = behavior.cfg.behavior.discount
    expected = lambda_returns(torch.stack(rewards), values, torch.stack(conts), discount, 1.0)[0]
    got = sequence_returns(model, behavior, start, task, tokens, actions, value=True)
    assert expected.std() > 0.1 and last_value.abs().min() > 0.01 and torch.stack(conts).std() > 0.01
    torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-5)
    without = sequence_returns(model, behavior, start, task, tokens, actions, value=False)
    weight = torch.stack(conts[1:]).prod(0) * discount**h
    torch.testing.assert_close(got - without, weight * last_value, rtol=1e-4, atol=1e-5)


@torch.no_grad()
def test_the_tree_search_scores_every_sequence_as_the_sequences_are_scored_one_by_one():
    model, behavior = _parts()
    start, task, tokens = _posterior(model, 3)
    seqs = torch.tensor(list(itertools.product(range(3), repeat=3)))  # (27, 3), product order
    for value in (False, True):
        tree = planning.tree_returns(model, behavior, start, task, tokens, 3, value=value)
        assert tree.shape == (3, 27)
        for i in range(3):
            acts = torch.nn.functional.one_hot(seqs.T, 3).float()  # (3, 27, 3)
            flat = sequence_returns(model, behavior, _repeat(start, i, 27), task[i].repeat(27),
                                    tokens[i].repeat(27, 1), acts, value=value)  # fmt: skip
            torch.testing.assert_close(tree[i], flat, rtol=1e-5, atol=1e-5)


@torch.no_grad()
def test_the_discrete_plan_takes_the_first_action_of_the_best_of_every_sequence():
    """Against a search written independently: each env alone, each of the 3^h sequences scored one
    by one, the first action of the highest score."""
    model, behavior = _parts()
    n, h = 4, 3
    post, task, tokens = _posterior(model, n)
    for value in (False, True):
        plan = Planner(PlanSettings(horizon=h, value=value), model, behavior, n)
        got = plan.act(post, task, tokens, torch.zeros(n))
        for i in range(n):
            best, best_first = -np.inf, None
            for seq in itertools.product(range(3), repeat=h):
                acts = torch.nn.functional.one_hot(torch.tensor(seq)[:, None], 3).float()
                score = float(sequence_returns(model, behavior, _one(post, i), task[i : i + 1], tokens[i : i + 1],
                                               acts, value=value)[0])  # fmt: skip
                if score > best:
                    best, best_first = score, seq[0]
            assert int(got[i]) == best_first, (value, i)


def test_mppi_finds_the_best_action_sequence_of_a_known_score(monkeypatch):
    """With a score whose optimum is known (a quadratic around a target sequence, one per env), the
    Box plan's refitted mean is that sequence and its first action is near the target's first."""
    model, behavior = _parts("button-press", n_tasks=1, obs_mode="state")
    n, h = 3, 3
    targets = torch.tensor([[0.5, -0.3, 0.2, 0.0], [-0.7, 0.6, -0.1, 0.4], [0.1, 0.1, -0.8, 0.9]])  # (n, A)
    target_seq = torch.stack([targets * (1 - 0.2 * k) for k in range(h)], 1)  # (n, h, A)

    def score(model_, behavior_, start, task, tokens, actions, *, value):
        s = actions.shape[1] // n
        acts = actions.reshape(h, n, s, -1).permute(1, 2, 0, 3)  # (n, s, h, A)
        return -((acts - target_seq[:, None]) ** 2).sum((2, 3)).reshape(-1)

    monkeypatch.setattr(planning, "sequence_returns", score)
    post, task, tokens = _posterior(model, n)
    torch.manual_seed(3)
    plan = Planner(PlanSettings(horizon=h), model, behavior, n)  # TD-MPC2's settings
    first = plan.act(post, task, tokens, torch.ones(n))
    # the refitted normal's mean is the optimum; the action, one elite drawn by weight, is near it
    # (over 30 seeds: mean within 0.048 of it, the action within 0.25 in norm; a uniform action: about 1.2)
    torch.testing.assert_close(plan.prev_mean, target_seq, atol=0.08, rtol=0)
    assert (first - targets).norm(dim=1).max() < 0.4


def test_mppi_keeps_the_previous_plan_only_within_an_episode():
    model, behavior = _parts("button-press", n_tasks=1, obs_mode="state")
    settings = PlanSettings(horizon=3, samples=32, elites=4, policy_samples=4, iterations=2)
    policy = PolicyState(model, behavior, 2, seed=0, plan=settings)
    obs, task, tokens = np.zeros((2, 39), np.float32), np.zeros(2, int), np.zeros((2, 2), int)
    act = policy.act(obs, task, tokens)
    assert act.shape == (2, 4) and np.abs(act).max() <= 1.0
    planner = policy.planner
    last = planner.prev_mean.clone()
    assert last.abs().sum() > 0
    policy.reset(1)  # env 1 starts a new episode: its warm start is dropped, env 0 keeps its own
    starts, initial_mean = [], planner.initial_mean
    planner.initial_mean = lambda first: starts.append(initial_mean(first)) or starts[-1]
    policy.act(obs, task, tokens)
    start = starts[0]
    torch.testing.assert_close(start[0, :2], last[0, 1:])
    assert torch.equal(start[0, 2], torch.zeros(4)) and torch.equal(start[1], torch.zeros(3, 4))
    again = PolicyState(model, behavior, 2, seed=0, plan=settings).act(obs, task, tokens)
    np.testing.assert_array_equal(again, act)  # a seeded policy's plan repeats


def test_plan_settings_errors_name_the_value_and_what_is_allowed():
    with pytest.raises(ValueError, match="unknown plan setting 'depth'; allowed: plan_horizon"):
        PlanSettings.from_options({"depth": "3"})
    with pytest.raises(ValueError, match="plan_horizon must be an int, got 'x'"):
        PlanSettings.from_options({"horizon": "x"})
    with pytest.raises(ValueError, match="plan_value must be true or false, got 'maybe'"):
        PlanSettings.from_options({"value": "maybe"})
    with pytest.raises(ValueError, match="plan_horizon must be >= 1, got 0"):
        PlanSettings(horizon=0)
    with pytest.raises(ValueError, match="plan_elites must be <= plan_samples=8"):
        PlanSettings(samples=8, policy_samples=2)
    with pytest.raises(ValueError, match="searches 6561 sequences, more than plan_max_sequences=4096"):
        PlanSettings(horizon=8).check(3, discrete=True)
    PlanSettings(horizon=8).check(4, discrete=False)  # MPPI samples; no limit by the horizon
    assert PlanSettings.from_options({"horizon": "2", "value": "off"}) == PlanSettings(horizon=2, value=False)
    assert PlanSettings(horizon=2).describe(discrete=True) == "horizon=2, value=true, tasks=all"
    with pytest.raises(ValueError, match="plan_tasks must be 'all' or 'unseen', got 'train'"):
        PlanSettings.from_options({"tasks": "train"})


def test_plan_tasks_unseen_plans_only_for_tasks_without_a_row():
    """In one batch, envs of tasks with a row act as the actor does, the others as the planner."""
    model, behavior = _parts()
    obs = np.random.default_rng(0).normal(size=(4, 6)).astype(np.float32)
    task, tokens = np.array([0, -1, 1, -1]), np.array([[0, 1, 2], [2, 1, 0], [1, 1, 1], [0, 0, 2]])

    def acts(plan):
        policy = PolicyState(model, behavior, 4, seed=0, plan=plan)
        return np.stack([policy.act(obs, task, tokens, deterministic=True) for _ in range(3)])

    actor, planner = acts(None), acts(PlanSettings(horizon=2, value=False))
    mixed = acts(PlanSettings(horizon=2, value=False, tasks="unseen"))
    assert (actor != planner).any()  # the two choosers differ on these states
    np.testing.assert_array_equal(mixed[:, [0, 2]], actor[:, [0, 2]])
    np.testing.assert_array_equal(mixed[:, [1, 3]], planner[:, [1, 3]])
