"""scripts/diagnose_control.py: its truth is the planner's, its statistics rank actions within a state."""

from __future__ import annotations

import numpy as np
import pytest
from project_paths import load_script

from compenv.envs.synthetic.process import get_process
from compenv.reference import PlannerAgent

ENV = {"process_seed": 5, "process_config": {"action_strength": 2.0, "action_binding": 0.8}}


@pytest.fixture(scope="module")
def diag():
    return load_script("scripts/diagnose_control.py")


def _states(n=64, seed=0):
    rng = np.random.default_rng(seed)
    tokens = rng.integers(0, 3, (n, 3))
    return rng.normal(0.0, 1.5, (n, 6)), tokens


def test_the_best_action_is_the_planners(diag):
    """The diagnostic's true best action (argmax of its per-action planner scores) is the action the
    reference planner takes, and each score is the best 4-step reward sum that starts with it."""
    process = get_process(ENV["process_seed"], ENV["process_config"])
    latents, tokens = _states()
    scores = diag.planner_scores(process, latents, tokens, 4)
    planner = PlannerAgent(horizon=4, **ENV)
    assert np.array_equal(scores.argmax(1), planner.plan(latents, tokens))
    # a first action's score is at least the reward sum of repeating it (one of the sequences it maximizes over)
    for a in range(3):
        s, total = latents, np.zeros(len(latents))
        for _ in range(4):
            s = process.transition_mean(s, np.full(len(s), a), tokens)
            total += process.emit(s)[1]
        assert np.all(scores[:, a] >= total - 1e-9)
    one = diag.one_step_rewards(process, latents, tokens)
    np.testing.assert_allclose(one, diag.planner_scores(process, latents, tokens, 1), rtol=0, atol=1e-12)


def test_centred_correlation_ignores_per_state_offsets_and_sees_the_ranking(diag):
    rng = np.random.default_rng(1)
    true = rng.normal(size=(200, 3))
    offset = rng.normal(0, 50, (200, 1))  # a state-blind offset, e.g. a lagging critic's
    assert diag.centred_corr(true + offset, true) == pytest.approx(1.0, abs=1e-12)
    assert diag.centred_corr(2 * true + offset, true) == pytest.approx(1.0, abs=1e-12)
    assert diag.centred_corr(-true, true) == pytest.approx(-1.0, abs=1e-12)
    # the pooled rank correlation is high for any offset shared by the actions of a state; the centred one is not
    noise = rng.normal(size=(200, 3))
    assert diag.spearman(noise + offset, true + offset) > 0.9
    assert abs(diag.centred_corr(noise + offset, true)) < 0.2


def test_the_task_only_classifier_is_each_tasks_majority_on_the_training_rows(diag):
    task = np.array([0, 0, 0, 0, 1, 1, 1, 1])
    best = np.array([2, 2, 1, 2, 0, 1, 0, 0])
    train = np.array([True, True, True, False, True, True, True, False])
    assert diag._majority(task, best, train) == 1.0  # task 0: 2, task 1: 0, both held-out rows right
    best[3] = 1
    assert diag._majority(task, best, train) == 0.5


def test_the_model_search_scores_each_first_action_by_its_best_predicted_return(diag):
    """``search_scores`` at horizon 1 is the reward head on the prior's mode after each action, and at
    horizon 2 the best continuation's discounted sum (weighted by the predicted continuation);
    ``model_search`` acts by its argmax (a tiny untrained model)."""
    import torch

    import compenv
    from agents.wm3c.agent import WM3CAgent
    from agents.wm3c.config import load_wm3c_config
    from agents.wm3c.loop import build_agent_parts

    cfg = load_wm3c_config("tiny", ["encoder=mlp", "eval_every=0"])
    env = compenv.make("synth-012", **ENV)
    torch.manual_seed(0)
    model, behavior = build_agent_parts(cfg, env.observation_space, env.action_space, 1, "synthetic")
    model.eval()
    with torch.no_grad():  # the heads start at zero output (every reward alike): give them a ranking
        for p in [*model.reward_head.parameters(), *model.cont_head.parameters()]:
            p.normal_(0.0, 0.5)
    agent = WM3CAgent(model, behavior, cfg, ["synth-012"], "synthetic", env_kwargs=ENV)
    start = model.initial(2)
    start = type(start)(torch.randn_like(start.deter), start.stoch, start.logits)
    row, tok = torch.tensor([0, -1]), torch.tensor([[0, 1, 2], [0, 1, 2]])
    discount = cfg.behavior.discount

    def step(state, actions):
        ctx = model.context(tok, 2)
        nxt = model.img_step(state, behavior.actor.encode(torch.as_tensor(actions)), ctx, sample=False)
        out = model.decode(nxt, row, tok)
        return nxt, out["reward"], out["cont"]

    with torch.no_grad():
        one = diag.search_scores(agent, start, row, tok, torch.as_tensor(PlannerAgent(horizon=1).sequences))
        two = diag.search_scores(agent, start, row, tok, torch.as_tensor(PlannerAgent(horizon=2).sequences))
        assert float(np.ptp(one, axis=1).min()) > 1e-3  # the actions' predicted rewards differ
        for a in range(3):
            nxt, r1, c1 = step(start, [a, a])
            torch.testing.assert_close(torch.as_tensor(one[:, a]), r1, atol=1e-5, rtol=1e-5)
            sums = torch.stack([r1 + discount * c1 * step(nxt, [b, b])[1] for b in range(3)], 1)
            torch.testing.assert_close(torch.as_tensor(two[:, a]), sums.max(1).values, atol=1e-5, rtol=1e-5)
    searcher = diag.model_search(agent, horizon=2)
    searcher.start_batch(["synth-012"])
    obs, _ = env.reset(seed=0)
    seqs = torch.as_tensor(PlannerAgent(horizon=2).sequences)
    for _ in range(3):
        action = searcher.act_batch(obs[None])
        post = searcher._batch[0].state  # the posterior the search started from
        with torch.no_grad():
            scores = diag.search_scores(agent, post, torch.tensor([0]), torch.tensor([[0, 1, 2]]), seqs)
        assert action.shape == (1,) and int(action[0]) == int(scores.argmax(1)[0])
        obs, *_ = env.step(int(action[0]))
    env.close()
