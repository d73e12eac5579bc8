"""Known answers for ``WorldModel.loss``: free bits per component, KL balancing, the masks' L1 gate.

The RSSM's ``observe`` is replaced by fixed posterior and prior states (leaf tensors), so that each
loss term can be compared with a value computed here by hand (KL by ``torch.distributions``).
"""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from agents.wm3c import WorldModel, load_wm3c_config
from agents.wm3c.world_model import State

VOCAB = [3, 3]  # m = 2 language components
B, T = 2, 3


def _model(**overrides):
    # no MI (it also reads the posterior's logits), MLP encoder on 6-dim vectors
    cfg = load_wm3c_config("tiny", {"encoder": "mlp", "mutual_information": False, **overrides})
    torch.manual_seed(0)
    return WorldModel(cfg, (6,), 3, 4, VOCAB)


def _batch(model):
    g = torch.Generator().manual_seed(0)
    is_first = torch.zeros(B, T)
    is_first[:, 0] = 1
    return {
        "obs": torch.randn(B, T, 6, generator=g),
        "prev_action": F.one_hot(torch.randint(0, 3, (B, T), generator=g), 3).float(),
        "reward": torch.randn(B, T, generator=g),
        "cont": torch.ones(B, T),
        "is_first": is_first,
        "task": torch.tensor([0, 1]),
        "tokens": torch.tensor([[0, 1], [2, 0]]),
    }


def _states(model, post_shift: torch.Tensor, seed: int = 1):
    """Posterior and prior over ``(B, T, G)``: the posterior's logits are the prior's plus noise times
    ``post_shift``, of shape ``(G,)`` or ``(B, T, G)``."""
    g = torch.Generator().manual_seed(seed)
    groups, s, k, d = model.groups, model.stoch_dim, model.cfg.model.classes, model.deter_dim
    prior_raw = torch.randn(B, T, groups, s, k, generator=g)
    noise = torch.randn(B, T, groups, s, k, generator=g)
    post_raw = prior_raw + post_shift.expand(B, T, groups)[..., None, None] * noise
    post_logits = post_raw.log_softmax(-1).requires_grad_()
    prior_logits = prior_raw.log_softmax(-1).requires_grad_()
    deter = torch.randn(B, T, groups, d, generator=g)
    stoch = F.one_hot(torch.randint(0, k, (B, T, groups, s), generator=g), k).float()
    return State(deter, stoch, post_logits), State(deter.clone(), stoch.clone(), prior_logits)


def _kl(post_logits, prior_logits):
    """``KL(post || prior)`` per ``(B, T, G)``, summed over the stochastic variables."""
    q = torch.distributions.Categorical(logits=post_logits)
    p = torch.distributions.Categorical(logits=prior_logits)
    return torch.distributions.kl_divergence(q, p).sum(-1)


def _loss(model, post, prior, monkeypatch, step=0):
    monkeypatch.setattr(model, "observe", lambda *args, **kwargs: (post, prior))
    return model.loss(_batch(model), step=step)


def test_free_bits_are_applied_per_component_with_free_bits_over_m(monkeypatch):
    model = _model(free_bits=1.0)
    # component 0 close to its prior (KL below 0.5 everywhere), component 1 far from it (above 0.5)
    post, prior = _states(model, torch.tensor([0.15, 6.0]))
    kl = _kl(post.logits.detach(), prior.logits.detach())
    assert kl[..., 0].max() < 0.5 < kl[..., 1].min()
    expected = torch.clamp(kl, min=0.5).sum(-1).mean().item()  # free_bits / m = 0.5 per component
    # the one-line breaks give other numbers: free bits not divided by m, or a clamp on the summed KL
    not_divided = torch.clamp(kl, min=1.0).sum(-1).mean().item()
    on_the_sum = torch.clamp(kl.sum(-1), min=1.0).mean().item()
    assert min(abs(expected - not_divided), abs(expected - on_the_sum)) > 0.05
    _, metrics, _ = _loss(model, post, prior, monkeypatch)
    assert metrics["loss/kl_dyn"] == pytest.approx(expected, rel=1e-5)
    assert metrics["loss/kl_rep"] == pytest.approx(expected, rel=1e-5)
    assert metrics["loss/trans"] == pytest.approx(0.5 * expected + 0.1 * expected, rel=1e-5)  # kl_dyn, kl_rep
    for i in range(2):  # the logged per-component KLs are before free bits
        assert metrics[f"kl/component{i}"] == pytest.approx(kl[..., i].mean().item(), rel=1e-5)


def test_baseline_free_bits_apply_to_its_one_latent(monkeypatch):
    model = _model(factorized=False, free_bits=1.0)
    assert model.groups == 1
    post, prior = _states(model, torch.tensor([[0.2, 3.0, 0.2], [3.0, 0.2, 3.0]]).unsqueeze(-1))
    kl = _kl(post.logits.detach(), prior.logits.detach())
    assert kl.min() < 1.0 < kl.max()  # some steps below the allowance, some above
    _, metrics, _ = _loss(model, post, prior, monkeypatch)
    assert metrics["loss/kl_dyn"] == pytest.approx(torch.clamp(kl, min=1.0).sum(-1).mean().item(), rel=1e-5)


@pytest.mark.parametrize("kl_dyn, kl_rep", [(0.5, 0.1), (1.0, 0.0), (0.0, 1.0)])
def test_kl_balancing_sends_kl_dyn_to_the_prior_and_kl_rep_to_the_posterior(monkeypatch, kl_dyn, kl_rep):
    model = _model(free_bits=1.0, kl_dyn=kl_dyn, kl_rep=kl_rep, trans_scale=2.0)
    post, prior = _states(model, torch.tensor([0.15, 6.0]))
    total, _, _ = _loss(model, post, prior, monkeypatch)
    grad_post, grad_prior = torch.autograd.grad(total, [post.logits, prior.logits])
    # by hand: d/d prior of kl_dyn * free-bits KL, d/d posterior of kl_rep * the same
    q = post.logits.detach().requires_grad_()
    p = prior.logits.detach().requires_grad_()
    clamped = torch.clamp(_kl(q, p), min=0.5).sum(-1).mean()
    want_post, want_prior = torch.autograd.grad(clamped, [q, p])
    torch.testing.assert_close(grad_prior, 2.0 * kl_dyn * want_prior, rtol=1e-4, atol=1e-7)
    torch.testing.assert_close(grad_post, 2.0 * kl_rep * want_post, rtol=1e-4, atol=1e-7)
    # a component within its free bits gets no KL gradient at all
    assert torch.all(grad_prior[:, :, 0] == 0) and torch.all(grad_post[:, :, 0] == 0)
    if kl_dyn:
        assert grad_prior[:, :, 1].abs().sum() > 0
    if kl_rep:
        assert grad_post[:, :, 1].abs().sum() > 0


def test_sparsity_term_is_each_masks_l1_while_its_ratio_is_below_the_threshold(monkeypatch):
    model = _model()
    cfg = model.cfg
    post, prior = _states(model, torch.tensor([0.5, 0.5]))
    deter = post.deter.reshape(B, T, -1)
    # the obs mask: three quarters of its gates closed (ratio 0.75 > sparsity_rate 0.25), so no L1
    with torch.no_grad():
        closed = deter.abs().amax((0, 1)) + 1.0
        model.masks["obs"].b_gate[: 3 * deter.shape[-1] // 4] = -closed[: 3 * deter.shape[-1] // 4]
        model.masks["reward"].b_gate.fill_(0.3)
    l1 = {name: torch.relu(deter.abs() + model.masks[name].b_gate).mean().item() for name in ("obs", "reward", "cont")}
    end = cfg.sparsity.sparsity_warmup  # the threshold has reached sparsity_rate
    _, at_end, _ = _loss(model, post, prior, monkeypatch, step=end)
    assert at_end["mask/threshold"] == pytest.approx(cfg.sparsity.sparsity_rate)
    assert at_end["mask/obs_ratio"] == pytest.approx(0.75)
    assert at_end["mask/reward_ratio"] == 0.0 and at_end["mask/cont_ratio"] == 0.0
    for name in l1:
        assert at_end[f"mask/{name}_l1"] == pytest.approx(l1[name], rel=1e-5)
    assert at_end["loss/spar"] == pytest.approx(l1["reward"] + l1["cont"], rel=1e-5)
    # at step 0 the threshold is 0: no ratio is below it, no penalty
    _, at_start, _ = _loss(model, post, prior, monkeypatch, step=0)
    assert at_start["mask/threshold"] == 0.0 and at_start["loss/spar"] == 0.0
    # the total carries sparsity_scale times the term
    total_1, _, _ = _loss(model, post, prior, monkeypatch, step=end)
    model.cfg = cfg.replace(sparsity_scale=3.0)
    total_3, _, _ = _loss(model, post, prior, monkeypatch, step=end)
    assert (total_3 - total_1).item() == pytest.approx(2.0 * at_end["loss/spar"], rel=1e-4)


def test_total_is_the_weighted_sum_of_its_terms(monkeypatch):
    model = _model(rep_scale=2.0, trans_scale=3.0, sparsity_scale=0.0)
    post, prior = _states(model, torch.tensor([0.5, 2.0]))
    total, m, _ = _loss(model, post, prior, monkeypatch)
    assert m["loss/rep"] == pytest.approx(m["loss/obs"] + m["loss/reward"] + m["loss/cont"], rel=1e-5)
    want = 2.0 * m["loss/rep"] + 3.0 * m["loss/trans"]
    if "loss/task_map" in m:  # the zero-shot task map's regression, where the model has one
        want += model.cfg.loss.task_map_scale * m["loss/task_map"]
    assert total.item() == pytest.approx(want, rel=1e-5)
    assert m["loss/total"] == pytest.approx(want, rel=1e-5)


def _mine_inputs(model, post, prior, batch, monkeypatch):
    monkeypatch.setattr(model, "observe", lambda *args, **kwargs: (post, prior))
    _, _, extras = model.loss(batch, step=0)
    return extras["mine_inputs"]


@pytest.mark.parametrize("features, past", [("state", True), ("sample", False)])
def test_mine_inputs_pair_each_step_with_its_own_past_and_leave_out_unknown_pasts(monkeypatch, features, past):
    """The estimators' samples, rebuilt by hand from a fixed posterior: each (b, t) sample holds its own
    components ``c_k,t`` (``deter`` and ``stoch`` of component k, or ``stoch`` only), its language label,
    and the shared ``[s_{t-1}, a_{t-1}]``: ``s_{t-1}`` is the previous step's components, zero at an
    episode start. A sequence's first step is left out unless an episode starts there (its past is
    unknown); without the past every step serves and the shared input is ``a_{t-1}`` alone.

    Sequence 0 starts an episode at t=0; sequence 1 starts mid-episode and a new episode begins at t=2.
    """
    model = _model(mutual_information=True, mine_features=features, mine_past=past, mine_samples=1000)
    m, groups, d = model.m, model.groups, model.deter_dim
    s, k = model.stoch_dim, model.cfg.model.classes
    g = torch.Generator().manual_seed(5)
    deter = torch.randn(B, T, groups, d, generator=g)
    stoch = torch.randn(B, T, groups, s, k, generator=g)  # distinct rows: each sample is recognisable
    logits = torch.randn(B, T, groups, s, k, generator=g).log_softmax(-1)
    post, prior = State(deter, stoch, logits.clone()), State(deter.clone(), stoch.clone(), logits.clone())
    batch = _batch(model)
    batch["is_first"] = torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    label, x, shared, perm = _mine_inputs(model, post, prior, batch, monkeypatch)

    def comp(b, t):  # (m, features) of step (b, t)
        parts = [deter[b, t].reshape(m, -1)] if features == "state" else []
        return torch.cat([*parts, stoch[b, t].reshape(m, -1)], -1)

    width = comp(0, 0).shape[-1]
    steps = [(b, t) for b in range(B) for t in range(T) if not past or t > 0 or batch["is_first"][b, t]]
    assert x.shape[0] == label.shape[0] == shared.shape[0] == len(steps) == (5 if past else 6)
    assert sorted(perm.tolist()) == list(range(len(steps)))  # the marginal's shuffle
    found = []
    for row in range(x.shape[0]):
        (b, t), *others = [(b, t) for b, t in steps if torch.equal(x[row, 0, :width], comp(b, t)[0])]
        assert not others
        found.append((b, t))
        for i in range(m):
            want_label = F.one_hot(batch["tokens"][b, i], label.shape[-1]).float()
            for kk in range(m):
                torch.testing.assert_close(label[row, i * m + kk], want_label)
                torch.testing.assert_close(x[row, i * m + kk, :width], comp(b, t)[kk])
        if past:
            starts = t == 0 or batch["is_first"][b, t] == 1
            prev = torch.zeros(m * width) if starts else comp(b, t - 1).reshape(-1)
            torch.testing.assert_close(shared[row], torch.cat([prev, batch["prev_action"][b, t]]))
        else:
            torch.testing.assert_close(shared[row], batch["prev_action"][b, t])
    assert sorted(found) == steps


def test_mine_takes_at_most_mine_samples_of_the_known_steps(monkeypatch):
    model = _model(mutual_information=True, mine_features="state", mine_samples=3)
    post, prior = _states(model, torch.tensor([1.0, 1.0]))
    label, x, shared, perm = _mine_inputs(model, post, prior, _batch(model), monkeypatch)
    assert x.shape[0] == label.shape[0] == shared.shape[0] == 3 and sorted(perm.tolist()) == [0, 1, 2]


def test_loss_is_taken_at_the_given_step_or_the_models_own(monkeypatch):
    """The sparsity threshold follows ``step`` when one is given, else the model's update count."""
    model = _model(sparsity_warmup=10, sparsity_rate=0.2)
    post, prior = _states(model, torch.tensor([1.0, 1.0]))
    monkeypatch.setattr(model, "observe", lambda *args, **kwargs: (post, prior))
    batch = _batch(model)
    half = model.schedules(5)["threshold"]
    assert 0.0 < half < 0.2
    model.step.fill_(10)
    assert model.loss(batch, step=5)[1]["mask/threshold"] == pytest.approx(half)
    assert model.loss(batch)[1]["mask/threshold"] == pytest.approx(0.2)  # the model's step, 10
    model.step.fill_(5)
    assert model.loss(batch)[1]["mask/threshold"] == pytest.approx(half)


def test_posterior_entropy_is_logged_in_nats_per_step(monkeypatch):
    model = _model()
    post, prior = _states(model, torch.tensor([1.0, 1.0]))
    _, metrics, _ = _loss(model, post, prior, monkeypatch)
    # summed over groups, variables and classes, averaged over (B, T)
    want = torch.distributions.Categorical(logits=post.logits).entropy().sum((-1, -2)).mean()
    assert metrics["post/entropy"] == pytest.approx(want.item(), rel=1e-5)


def _task_map_by_hand(model, batch):
    """``mean over the tasks with a row of |map(e(tokens)) - z_task|^2``, from the parameters."""
    with torch.no_grad():
        offsets = torch.tensor([0, *VOCAB[:-1]]).cumsum(0)
        emb = model.token_embedding.weight[batch["tokens"] + offsets].flatten(-2)  # (B, m * token_dim)
        err = ((model.task_map(emb) - model.task_embedding.weight[batch["task"].clamp(min=0)]) ** 2).sum(-1)
        known = [i for i, task in enumerate(batch["task"].tolist()) if task >= 0]
        return sum(err[i].item() for i in known) / max(len(known), 1)


@pytest.mark.parametrize("tasks", [[0, 1], [0, -1], [-1, -1]])
def test_task_map_loss_is_the_squared_error_averaged_over_the_tasks_with_a_row(monkeypatch, tasks):
    """The zero-shot map regresses onto the table's rows: squared error summed over z's entries,
    averaged over the batch's tasks that have a row (id >= 0, task 0 included); a task without one
    (id -1, read through the map itself) adds nothing, and none at all gives 0."""
    model = _model(task_map_scale=2.0)
    post, prior = _states(model, torch.tensor([0.5, 0.5]))
    monkeypatch.setattr(model, "observe", lambda *args, **kwargs: (post, prior))
    batch = _batch(model)
    batch["task"] = torch.tensor(tasks)
    want = _task_map_by_hand(model, batch)
    assert (want > 0.01) == (tasks != [-1, -1])
    total, metrics, _ = model.loss(batch, step=0)
    assert metrics["loss/task_map"] == pytest.approx(want, rel=1e-5)
    others = metrics["loss/rep"] + metrics["loss/trans"] + metrics["loss/spar"]
    assert total.item() == pytest.approx(others + 2.0 * want, rel=1e-5)


def test_loss_reads_the_posterior_of_the_batchs_tokens():
    """The real ``observe``: the loss's KL and entropy are those of ``observe`` run on the batch's
    tokens (the same sampling seed), and other tokens give another posterior."""
    model = _model()
    batch = _batch(model)
    args = batch["obs"], batch["prev_action"], batch["is_first"]

    def kl_and_entropy(tokens, seed=3):
        torch.manual_seed(seed)
        with torch.no_grad():
            post, prior = model.observe(*args, tokens)
        kl = _kl(post.logits, prior.logits).mean((0, 1))  # per component, before free bits
        entropy = torch.distributions.Categorical(logits=post.logits).entropy().sum((-1, -2)).mean().item()
        return kl, entropy

    kl, entropy = kl_and_entropy(batch["tokens"])
    other_kl, other_entropy = kl_and_entropy(torch.tensor([[1, 2], [0, 1]]))
    assert (other_kl - kl).abs().min() > 1e-4 and abs(other_entropy - entropy) > 1e-4
    torch.manual_seed(3)
    _, metrics, _ = model.loss(batch, step=0)
    for i in range(model.m):
        assert metrics[f"kl/component{i}"] == pytest.approx(kl[i].item(), rel=1e-5)
    assert metrics["post/entropy"] == pytest.approx(entropy, rel=1e-5)


@pytest.mark.parametrize("maximize_after, minimize_after", [(0, 100), (100, 0), (0, 2)])
def test_mi_term_is_minus_the_max_bounds_plus_the_min_bounds_each_once_switched_on(
    monkeypatch, maximize_after, minimize_after
):
    """At step 4: ``l_mi = -sum_i I_max_i`` once maximizing, ``+ sum_{i != j} I_min_ij`` once
    minimizing (each switch alone, then both), the bounds recomputed by hand from the estimator's
    inputs; the total carries ``mi_coef * l_mi``, ``mi_coef`` the cosine ramp from the first switch."""
    model = _model(
        mutual_information=True,
        mine_maximize_after=maximize_after,
        mine_minimize_after=minimize_after,
        mi_anneal_steps=10,
        mi_scale=5.0,
    )
    post, prior = _states(model, torch.tensor([1.0, 1.0]))
    monkeypatch.setattr(model, "observe", lambda *args, **kwargs: (post, prior))
    step, m = 4, model.m
    total, metrics, extras = model.loss(_batch(model), step=step)
    label, x, shared, perm = extras["mine_inputs"]
    with torch.no_grad():
        t_joint, t_marg = model.mine(label, x, shared, perm)
    n = t_joint.shape[0]
    bounds = (t_joint.mean(0) - (torch.logsumexp(t_marg, 0) - math.log(n))).reshape(m, m)
    i_max = sum(bounds[i, i].item() for i in range(m))
    i_min = sum(bounds[i, j].item() for i in range(m) for j in range(m) if i != j)
    maximize, minimize = step >= maximize_after, step >= minimize_after
    want = (-i_max if maximize else 0.0) + (i_min if minimize else 0.0)
    assert abs(i_max) > 1e-3 and abs(i_min) > 1e-3
    assert metrics["mi/max_sum"] == pytest.approx(i_max, rel=1e-4, abs=1e-6)
    assert metrics["mi/min_sum"] == pytest.approx(i_min, rel=1e-4, abs=1e-6)
    assert metrics["loss/mi"] == pytest.approx(want, rel=1e-4, abs=1e-6)
    coef = 0.5 * 5.0 * (1.0 - math.cos(math.pi * (step - min(maximize_after, minimize_after)) / 10))
    assert metrics["mi/coef"] == pytest.approx(coef)
    others = metrics["loss/rep"] + metrics["loss/trans"] + metrics["loss/spar"] + metrics["loss/task_map"]
    assert total.item() - others == pytest.approx(coef * want, abs=1e-4)
    assert metrics["loss/total"] == pytest.approx(total.item())


def test_posterior_entropy_term_adds_its_coefficient_times_the_entropy(monkeypatch):
    model = _model()
    post, prior = _states(model, torch.tensor([1.0, 1.0]))
    entropy = torch.distributions.Categorical(logits=post.logits.detach()).entropy().sum((-1, -2)).mean().item()
    without, _, _ = _loss(model, post, prior, monkeypatch)
    model.cfg = model.cfg.replace(post_entropy=0.5)
    with_term, metrics, _ = _loss(model, post, prior, monkeypatch)
    assert (with_term - without).item() == pytest.approx(0.5 * entropy, rel=1e-4)
    assert metrics["loss/total"] == pytest.approx(with_term.item())
