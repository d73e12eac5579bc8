"""Known answers for ``WorldModel.loss``: free bits per component, KL balancing, the masks' L1 gate.

The RSSM's ``observe`` is replaced by fixed posterior and prior states (leaf tensors), so that each
loss term can be compared with a value computed here by hand (KL by ``torch.distributions``).
"""

from __future__ import annotations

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
