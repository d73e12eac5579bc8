"""WM3C world model: shapes, losses, KL, masks, schedules, MINE, ablations, checkpoints, identify."""

from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest
import torch
import torch.nn.functional as F
import yaml
from project_paths import ROOT

import compenv.io
from agents.common import CheckpointError, ConfigError, RunDir, config_to_dict
from agents.wm3c import WorldModel, categorical_kl, load_wm3c_config
from agents.wm3c.fit import Sequences, fit
from agents.wm3c.masks import GatedMask, cosine_schedule, sparsity_penalty
from agents.wm3c.mine import MINEGroup
from agents.wm3c.networks import BATCHED_MIN, GroupLinear, TwoHotHead, VectorDecoder, VectorEncoder, symlog

VOCAB = [3, 3, 3]


def _model(preset="tiny", **overrides):
    cfg = load_wm3c_config(preset, overrides)
    shape = (6,) if cfg.model.encoder == "mlp" else (cfg.model.image_size, cfg.model.image_size, 3)
    torch.manual_seed(0)
    return WorldModel(cfg, shape, 3, 5, VOCAB), cfg


def _batch(model, b=3, t=4, seed=0):
    g = torch.Generator().manual_seed(seed)
    shape = model.obs_shape
    obs = torch.randn(b, t, *shape, generator=g) if len(shape) == 1 else torch.randint(0, 256, (b, t, *shape))
    actions = F.one_hot(torch.randint(0, 3, (b, t), generator=g), 3).float()
    is_first = torch.zeros(b, t)
    is_first[:, 0] = 1
    return {
        "obs": obs,
        "prev_action": actions,
        "reward": torch.randn(b, t, generator=g),
        "cont": torch.ones(b, t),
        "is_first": is_first,
        "task": torch.randint(0, 5, (b,), generator=g),
        "tokens": torch.randint(0, 3, (b, 3), generator=g),
    }


@pytest.mark.parametrize("preset", ["paper", "small", "tiny", "synthetic"])
def test_shapes_for_each_preset(preset):
    model, cfg = _model(preset)
    batch = _batch(model, b=2, t=2)
    with torch.no_grad():
        post, prior = model.observe(batch["obs"], batch["prev_action"], batch["is_first"], batch["tokens"])
        out = model.decode(post, batch["task"])
    assert post.deter.shape == (2, 2, 3, cfg.model.deter)
    assert post.stoch.shape == prior.logits.shape == (2, 2, 3, cfg.model.stoch, cfg.model.classes)
    assert torch.allclose(post.stoch.sum(-1), torch.ones(2, 2, 3, cfg.model.stoch))  # one-hot samples
    assert out["obs"].shape == batch["obs"].shape
    assert out["reward"].shape == out["cont"].shape == (2, 2)
    assert model.component_features(post).shape == (2, 2, 3, cfg.model.stoch * cfg.model.classes)
    mode = model.component_features(post, "mode")
    assert mode.shape == (2, 2, 3, cfg.model.stoch * cfg.model.classes) and set(mode.unique().tolist()) <= {0.0, 1.0}
    assert model.component_features(post, "state").shape == (
        2,
        2,
        3,
        cfg.model.deter + cfg.model.stoch * cfg.model.classes,
    )
    with pytest.raises(ValueError, match="unknown component feature kind 'deter'"):
        model.component_features(post, "deter")


def test_paper_preset_matches_the_table():
    cfg = load_wm3c_config("paper")
    assert (cfg.model.deter, cfg.model.stoch, cfg.model.classes, cfg.model.cnn_depth) == (512, 16, 32, 48)
    assert (cfg.model.task_dim, cfg.model.token_dim, cfg.optim.batch_size, cfg.optim.batch_length) == (128, 128, 50, 50)
    assert cfg.sparsity.sparsity_rate == 0.25 and cfg.mine.mine_maximize_after == cfg.mine.mine_minimize_after == 10000


def test_unknown_key_and_bad_value_are_errors():
    with pytest.raises(ConfigError, match="bogus"):
        load_wm3c_config("tiny", ["bogus=1"])
    with pytest.raises(ConfigError, match="sparsity_rate"):
        load_wm3c_config("tiny", ["sparsity_rate=1.5"])
    with pytest.raises(ConfigError, match="unknown preset"):
        load_wm3c_config("huge")


@pytest.mark.parametrize("unimix", [0.01, 0.0])
def test_every_loss_term_is_finite_and_logged(unimix):
    model, cfg = _model("tiny", encoder="mlp", unimix=unimix)
    # sequences that start mid-episode (no is_first at t=0) and a large raw logit: no NaN anywhere
    batch = _batch(model)
    batch["is_first"][:, 0] = 0
    total, metrics, _ = model.loss(batch, step=cfg.mine.mine_maximize_after + 1)
    assert torch.isfinite(total)
    assert torch.isfinite(model._logits(torch.full((2, model.stoch_dim * cfg.model.classes), 200.0))).all()
    for key in (
        "loss/rep",
        "loss/obs",
        "loss/reward",
        "loss/cont",
        "loss/trans",
        "loss/mi",
        "loss/spar",
        "loss/total",
        "mi/max_sum",
        "mi/min_sum",
    ):
        assert key in metrics and math.isfinite(metrics[key]), key
    total.backward()
    grads = [p.grad for p in model.world_model_parameters() if p.grad is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads)
    # the MINE estimators are not trained by the world-model loss
    assert all(p.grad is None for p in model.mine.parameters())


@pytest.mark.parametrize("features", ["probs", "sample", "state"])
def test_mi_term_reaches_the_representation_model_with_each_feature_kind(features):
    # only the MI term in the loss: its gradient must reach the posterior (straight-through for samples)
    model, cfg = _model(
        "tiny", encoder="mlp", mine_features=features, rep_scale=0.0, trans_scale=0.0, sparsity_scale=0.0
    )
    step = cfg.mine.mine_maximize_after + cfg.mine.mi_anneal_steps
    assert model.schedules(step)["mi_coef"] == pytest.approx(cfg.loss.mi_scale)
    total, metrics, extras = model.loss(_batch(model, b=4, t=6), step=step)
    assert metrics["loss/mi"] != 0.0 and torch.isfinite(total)
    label, x, _, _ = extras["mine_inputs"]
    codes = model.stoch_dim * cfg.model.classes
    deter = cfg.model.deter if features == "state" else 0
    assert x.shape[-1] == deter + codes + max(VOCAB)  # [c_k, l_k] per estimator
    comp = x[..., deter : deter + codes]
    if features == "probs":
        assert ((comp > 0) & (comp < 1)).any()
    else:  # the estimators see one-hot codes (up to straight-through rounding)
        assert torch.allclose(comp, comp.round(), atol=1e-6)
    total.backward()
    grad = model.post_out.weight.grad
    assert grad is not None and torch.isfinite(grad).all() and grad.abs().sum() > 0


@pytest.mark.parametrize("kind", ["standardize", "whiten"])
def test_identify_normalizes_observations_with_the_train_statistics(kind):
    from agents.wm3c.identify import observation_normalizer, rollouts_to_sequences
    from compenv import synthetic

    ro = synthetic.rollouts("synthetic", "train", episodes=24, length=10, seed=0)
    normalizer = observation_normalizer(ro.observations, kind)
    obs = rollouts_to_sequences(ro, {}, synthetic.N_ACTIONS, normalizer).obs.double().reshape(-1, 6)
    assert torch.allclose(obs.mean(0), torch.zeros(6, dtype=torch.float64), atol=1e-4)
    cov = torch.cov(obs.T, correction=0)
    if kind == "whiten":  # identity covariance
        assert torch.allclose(cov, torch.eye(6, dtype=torch.float64), atol=1e-3)
    else:  # unit variances, correlations kept
        assert torch.allclose(cov.diagonal(), torch.ones(6, dtype=torch.float64), atol=1e-3)
        assert (cov - torch.diag(cov.diagonal())).abs().max() > 0.1
    assert observation_normalizer(ro.observations, "none") is None
    raw = rollouts_to_sequences(ro, {}, synthetic.N_ACTIONS)
    assert torch.equal(raw.obs, torch.as_tensor(ro.observations, dtype=torch.float32))
    with pytest.raises(ValueError, match="unknown observation normalization 'pca'"):
        observation_normalizer(ro.observations, "pca")


def test_the_observation_normalizer_round_trips_through_its_file(tmp_path):
    from agents.wm3c.identify import load_observation_normalizer, observation_normalizer, save_observation_normalizer
    from compenv import synthetic

    ro = synthetic.rollouts("synthetic", "train", episodes=24, length=10, seed=0)
    whiten = observation_normalizer(ro.observations, "whiten")
    save_observation_normalizer(tmp_path / "w.npz", "whiten", whiten)
    mean, matrix = load_observation_normalizer(tmp_path / "w.npz")
    assert np.array_equal(mean, whiten[0]) and np.array_equal(matrix, whiten[1])
    save_observation_normalizer(tmp_path / "run" / "obs_normalizer.npz", "none", None)
    assert load_observation_normalizer(tmp_path / "run") is None  # a run folder finds its file
    with pytest.raises(FileNotFoundError, match="no observation normalizer at"):
        load_observation_normalizer(tmp_path / "missing")


def test_overfitting_a_fixed_batch_drives_the_representation_loss_down():
    model, _ = _model("tiny", encoder="mlp", lr=3e-3)
    opts = model.make_optimizers()
    batch = _batch(model, b=4, t=6)
    first = model.update(batch, opts)["loss/rep"]
    for _ in range(150):
        last = model.update(batch, opts)["loss/rep"]
    assert last < 0.5 * first, (first, last)
    assert int(model.step) == 151


def test_posterior_entropy_term_adds_its_weight_times_the_code_entropy():
    model, cfg = _model("tiny", encoder="mlp")
    batch, step = _batch(model), cfg.mine.mine_maximize_after + 1
    torch.manual_seed(3)  # MINE draws a random subset of samples: the same one for both losses
    base, metrics, extras = model.loss(batch, step=step)
    # nats per step: the entropies of every stochastic variable of every component, summed
    want = torch.distributions.Categorical(logits=extras["post"].logits).entropy().sum((-1, -2)).mean()
    assert metrics["post/entropy"] == pytest.approx(want.item(), rel=1e-5)
    assert want.item() > 1.0  # an untrained posterior is broad, so the check below is not 0 == 0
    model.cfg.loss.post_entropy = 0.25
    torch.manual_seed(3)
    sharpened, _, _ = model.loss(batch, step=step)
    assert (sharpened - base).item() == pytest.approx(0.25 * want.item(), rel=1e-4)


def test_component_wise_kl_is_the_sum_of_per_component_kls():
    g = torch.Generator().manual_seed(1)
    post, prior = torch.randn(5, 3, 4, 6, generator=g), torch.randn(5, 3, 4, 6, generator=g)
    kl = categorical_kl(post, prior)  # (5, 3): one KL per component
    for i in range(3):
        dist_q = torch.distributions.Categorical(logits=post[:, i])
        dist_p = torch.distributions.Categorical(logits=prior[:, i])
        per = torch.distributions.kl_divergence(dist_q, dist_p).sum(-1)
        assert torch.allclose(kl[:, i], per, atol=1e-5)
    joint = torch.distributions.kl_divergence(
        torch.distributions.Categorical(logits=post.reshape(5, -1, 6)),
        torch.distributions.Categorical(logits=prior.reshape(5, -1, 6)),
    ).sum(-1)
    assert torch.allclose(kl.sum(-1), joint, atol=1e-5)


def test_gate_passes_and_blocks_and_l1_is_switched_by_the_ratio():
    mask = GatedMask(4)
    with torch.no_grad():
        mask.b_gate.copy_(torch.tensor([-1.0, -1.0, 0.5, 0.5]))
        mask.r_mag.copy_(torch.log(torch.tensor([2.0, 2.0, 2.0, 2.0])))
        mask.b_mag.copy_(torch.tensor([0.1, 0.1, 0.1, 0.1]))
    x = torch.tensor([[2.0, 0.5, -0.2, 0.0]])  # |x| + b: 1, -0.5, 0.7, 0.5
    out, l1, ratio = mask(x)
    assert torch.allclose(out, torch.tensor([[4.1, 0.0, -0.3, 0.1]]))
    assert ratio.item() == pytest.approx(0.25)
    assert l1.item() == pytest.approx((1.0 + 0.0 + 0.7 + 0.5) / 4)
    assert sparsity_penalty(l1, ratio, threshold=0.3).item() == pytest.approx(l1.item())  # below: active
    assert sparsity_penalty(l1, ratio, threshold=0.25).item() == 0.0  # not below: off
    assert sparsity_penalty(l1, ratio, threshold=0.1).item() == 0.0
    # straight-through: the gate's parameter gets a gradient although the gate is a step function
    out.sum().backward()
    assert mask.b_gate.grad is not None and torch.all(mask.b_gate.grad != 0)


@pytest.mark.parametrize("in_dim,out_dim", [(8, 12), (64, 128)])
def test_grouped_layer_flat_form_is_each_groups_own_map(in_dim, out_dim):
    # both forms of block(): block-diagonal below BATCHED_MIN weights per group, batched above it
    torch.manual_seed(0)
    layer = GroupLinear(3, in_dim, out_dim)
    bias = torch.randn(3, out_dim)
    with torch.no_grad():
        layer.bias.copy_(bias)
    block = layer.block()
    assert block.dim() == (3 if in_dim * out_dim >= BATCHED_MIN else 2)
    x = torch.randn(5, 4, 3 * in_dim)
    out = layer.flat(x, block)
    xs = x.reshape(5, 4, 3, in_dim)
    expected = torch.cat([xs[..., g, :] @ layer.weight[g] + bias[g] for g in range(3)], -1)  # group by group
    torch.testing.assert_close(out, expected)
    out.square().sum().backward()
    grad = layer.weight.grad.clone()
    layer.weight.grad = None
    expected_w = layer.weight.detach().clone().requires_grad_()
    sum((xs[..., g, :] @ expected_w[g] + bias[g]).square().sum() for g in range(3)).backward()
    torch.testing.assert_close(grad, expected_w.grad)


def test_latent_sampler_draws_each_class_at_its_probability_and_passes_gradients_straight_through():
    probs = torch.tensor([[0.0, 0.5, 0.2, 0.3], [0.05, 0.0, 0.0, 0.95], [1.0, 0.0, 0.0, 0.0]])
    logits = torch.log(probs.clamp(min=1e-30)).expand(100_000, 3, 4).clone().requires_grad_()
    torch.manual_seed(0)
    sample = WorldModel._sample(logits)
    onehot = sample.detach().round()
    torch.testing.assert_close(sample.detach(), onehot)  # one-hot values (the straight-through terms cancel)
    assert torch.all(onehot.sum(-1) == 1)
    freq = onehot.mean(0)
    assert torch.all(freq[probs == 0] == 0)  # a class of probability 0 is never drawn
    torch.testing.assert_close(freq, probs, atol=0.006, rtol=0)  # 4 binomial std at n = 1e5
    (sample * torch.arange(4.0)).sum().backward()  # straight through: d sample / d probs is the identity
    p = logits.softmax(-1).detach()
    expected = p * (torch.arange(4.0) - (p * torch.arange(4.0)).sum(-1, keepdim=True))
    torch.testing.assert_close(logits.grad, expected)
    mode = WorldModel._sample(logits[:1], sample=False)
    assert mode.argmax(-1).tolist() == [[1, 3, 0]]


def test_cosine_schedule_hits_its_endpoints():
    assert cosine_schedule(0, 100, 0.0, 0.25) == 0.0
    assert cosine_schedule(100, 100, 0.0, 0.25) == pytest.approx(0.25)
    assert cosine_schedule(500, 100, 0.0, 0.25) == pytest.approx(0.25)
    assert cosine_schedule(50, 100, 0.0, 0.25) == pytest.approx(0.125)
    assert cosine_schedule(0, 100, 1.0, 0.0) == pytest.approx(1.0)
    assert cosine_schedule(100, 100, 1.0, 0.0) == pytest.approx(0.0)
    assert cosine_schedule(5, 0, 0.0, 2.0) == 2.0
    model, cfg = _model("tiny")
    assert model.schedules(0)["threshold"] == 0.0 and model.schedules(0)["mi_coef"] == 0.0
    end = model.schedules(cfg.sparsity.sparsity_warmup + cfg.mine.mine_maximize_after + cfg.mine.mi_anneal_steps)
    assert end["threshold"] == pytest.approx(cfg.sparsity.sparsity_rate) and end["mi_coef"] == pytest.approx(
        cfg.loss.mi_scale
    )
    assert model.schedules(cfg.mine.mine_maximize_after - 1)["maximize"] == 0.0
    assert model.schedules(cfg.mine.mine_maximize_after)["maximize"] == 1.0


def test_vector_encoder_sees_the_observation_scale():
    # LayerNorm after a bias-free linear layer is blind to its input's norm: without biases this
    # ratio is 0.019 (enc(1.5 x) all but enc(x) on a 6-dim observation); with them, 0.19.
    torch.manual_seed(0)
    enc = VectorEncoder(6, 128, 2)
    x = 0.5 * torch.randn(512, 6)
    with torch.no_grad():
        base, scaled, other = enc(x), enc(1.5 * x), enc(x[torch.randperm(len(x))])
    ratio = (base - scaled).norm(dim=-1).mean() / (base - other).norm(dim=-1).mean()
    assert ratio > 0.1


def test_symlog_obs_switch():
    torch.manual_seed(0)
    obs, pred = 3.0 * torch.randn(64, 6), torch.randn(64, 6)
    enc_log, enc_raw = VectorEncoder(6, 32, 1), VectorEncoder(6, 32, 1, symlog=False)
    enc_raw.load_state_dict(enc_log.state_dict())
    with torch.no_grad():
        assert torch.allclose(enc_log(obs), enc_raw(symlog(obs)))
        assert not torch.allclose(enc_log(obs), enc_raw(obs))
    dec_log, dec_raw = VectorDecoder(8, 6, 32, 1), VectorDecoder(8, 6, 32, 1, symlog=False)
    assert torch.allclose(dec_raw.loss(pred, obs), ((pred - obs) ** 2).sum(-1))
    assert torch.allclose(dec_log.loss(pred, obs), ((pred - symlog(obs)) ** 2).sum(-1))
    assert torch.equal(dec_raw.decode(pred), pred)
    assert torch.allclose(dec_log.decode(symlog(obs)), obs, atol=1e-4)
    model, _ = _model(encoder="mlp", symlog_obs=False)
    assert model.encoder.symlog is False and model.obs_decoder.symlog is False
    assert _model(encoder="mlp")[0].encoder.symlog is True


def _mine_estimate(rho: float, steps: int = 1500, n: int = 512) -> float:
    torch.manual_seed(0)
    mine = MINEGroup(1, 1, 1, 0, 64, ma_rate=0.01)
    opt = torch.optim.Adam(mine.parameters(), lr=1e-3)
    estimates = []
    for step in range(steps):
        x = torch.randn(n, 1, 1)
        y = rho * x + math.sqrt(1 - rho**2) * torch.randn(n, 1, 1)
        loss, bound = mine.estimator_loss(x, y, torch.zeros(n, 0), torch.randperm(n))
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step >= steps - 200:
            estimates.append(bound.item())
    return float(np.mean(estimates))


@pytest.mark.slow
def test_mine_separates_correlated_from_independent_gaussians():
    rho = 0.8
    analytic = -0.5 * math.log(1 - rho**2)  # 0.511 nats
    correlated, independent = _mine_estimate(rho), _mine_estimate(0.0)
    assert abs(correlated - analytic) < 0.15, (correlated, analytic)
    assert independent < 0.05 and correlated > independent + 0.3


def test_ablation_switches_change_the_parameter_set():
    def names(**kw):
        return {n.split(".")[0] for n, _ in _model("tiny", **kw)[0].named_parameters()}

    full = names()
    assert {"token_embedding", "task_embedding", "mine", "masks"} <= full
    assert "mine" not in names(mutual_information=False)
    assert "masks" not in names(masks=False)
    assert "task_embedding" not in names(task_embedding=False)
    full_layers = {n.split(".")[0] for n, _ in _model("tiny")[0].named_parameters()}
    assert "post_token" in full_layers
    assert "post_token" not in {
        n.split(".")[0] for n, _ in _model("tiny", posterior_tokens=False)[0].named_parameters()
    }
    own = {n.split(".")[0] for n, _ in _model("tiny", transition_inputs="own")[0].named_parameters()}
    assert "img_own" in own and "img_own" not in full_layers
    base = names(factorized=False)
    assert not base & {"token_embedding", "task_embedding", "mine"}
    # the baseline's latent has the same total size, as one component
    model, cfg = _model("tiny", factorized=False)
    assert model.groups == 1 and model.deter_dim == 3 * cfg.model.deter and model.stoch_dim == 3 * cfg.model.stoch
    post, _ = model.observe(*(_batch(model)[k] for k in ("obs", "prev_action", "is_first", "tokens")))
    assert model.component_features(post).shape[-2:] == (3, cfg.model.stoch * cfg.model.classes)  # 3 contiguous slices
    state = model.component_features(post, "state")
    assert state.shape[-2:] == (3, cfg.model.deter + cfg.model.stoch * cfg.model.classes)
    assert torch.equal(state[..., 1, : cfg.model.deter], post.deter[..., 0, cfg.model.deter : 2 * cfg.model.deter])


def test_two_hot_encodes_the_symlog_value():
    head = TwoHotHead(4, 8, 1, bins=255)
    target = torch.tensor([0.0, 1.5, -3.0, 100.0])
    enc = head.two_hot(target)
    assert torch.allclose(enc.sum(-1), torch.ones(4))
    logits = torch.log(enc.clamp(min=1e-12))
    assert torch.allclose(head.mean(logits), target, rtol=1e-3, atol=1e-4)


def test_two_hot_loss_of_several_targets_is_the_weighted_sum_of_their_cross_entropies():
    head = TwoHotHead(4, 8, 1, bins=255)
    g = torch.Generator().manual_seed(0)
    logits = torch.randn(3, 5, 255, generator=g) * 3
    first, second = torch.randn(3, 5, generator=g) * 50, torch.randn(3, 5, generator=g)
    by_hand = [-(head.two_hot(t) * logits.log_softmax(-1)).sum(-1) for t in (first, second)]
    torch.testing.assert_close(head.loss(logits, first), by_hand[0])
    torch.testing.assert_close(head.loss(logits, first, (0.7, second)), by_hand[0] + 0.7 * by_hand[1])


def _sequences(e=6, t=10):
    g = torch.Generator().manual_seed(3)
    return Sequences(
        obs=torch.randn(e, t, 6, generator=g),
        prev_action=F.one_hot(torch.randint(0, 3, (e, t), generator=g), 3).float(),
        reward=torch.randn(e, t, generator=g),
        cont=torch.ones(e, t),
        task=torch.randint(0, 5, (e,), generator=g),
        tokens=torch.randint(0, 3, (e, 3), generator=g),
    )


def test_checkpoint_resume_gives_identical_parameters_and_continues_the_step(tmp_path):
    data = _sequences()
    straight, cfg20 = _model("tiny", encoder="mlp", steps=20)
    fit(
        straight, data, cfg20, RunDir.create(tmp_path / "a", agent="wm3c", config=config_to_dict(cfg20)), progress=False
    )
    first, cfg10 = _model("tiny", encoder="mlp", steps=10)
    run = RunDir.create(tmp_path / "b", agent="wm3c", config=config_to_dict(cfg10))
    fit(first, data, cfg10, run, progress=False)
    assert int(first.step) == 10
    resumed, _ = _model("tiny", encoder="mlp", steps=20)
    fit(
        resumed,
        data,
        cfg20,
        RunDir.create(
            tmp_path / "b", agent="wm3c", config=config_to_dict(cfg20), resume=True, ignore_keys=("run.steps",)
        ),
        resume=True,
        progress=False,
    )
    assert int(resumed.step) == 20
    for (name, a), (_, b) in zip(straight.state_dict().items(), resumed.state_dict().items(), strict=True):
        assert torch.equal(a, b), name
    steps = [r["step"] for r in run.metrics()]
    assert steps == sorted(steps) and steps[-1] == 20
    # every logged row says how fast the updates ran, the resumed ones too
    assert all(0 < r["speed/updates_per_s"] < float("inf") for r in run.metrics())
    # a checkpoint from another config is refused, naming the key
    other, cfg_other = _model("tiny", encoder="mlp", steps=20, deter=8)
    with pytest.raises(CheckpointError, match="deter"):
        fit(other, data, cfg_other, run, resume=True, progress=False)


@pytest.mark.slow
def test_identify_on_tiny_sizes_completes(tmp_path, monkeypatch):
    from agents.wm3c.cli import main

    out = tmp_path / "ident"
    args = ["identify", "--preset", "tiny", "--set", "encoder=mlp", "--set", "process_seed=1"]  # not the default draw
    assert main([*args, "--out", str(out), "--no-progress"]) == 0
    summary = json.loads((out / "identification.json").read_text())
    assert summary["process_seed"] == 1
    # the same run on the default draw trains on other data: another result, to the last digit
    # (with weight snapshots every 8 updates, which change nothing of the training)
    p0 = tmp_path / "p0"
    assert main([*args[:-2], "--set", "snapshot_every=8", "--out", str(p0), "--no-progress"]) == 0
    other = json.loads((p0 / "identification.json").read_text())
    assert other["block_r2"] != summary["block_r2"]
    # the identification-over-training curve: the untrained model, each snapshot, the last update
    curve = json.loads((p0 / "identification_curve.json").read_text())
    assert curve == other["curve"] and curve["steps"] == [0, 8, 16, 20]
    assert [p.name for p in sorted((p0 / "snapshots").iterdir())] == [
        "step-0000000.pt",
        "step-0000008.pt",
        "step-0000016.pt",
    ]
    assert curve["diagonal"][-1] == other["diagonal"] and curve["off_diagonal_mean"][-1] == other["off_diagonal_mean"]
    assert curve["diagonal_mean"][-1] == pytest.approx(np.mean(other["diagonal"]))
    assert len(set(map(tuple, curve["diagonal"]))) == 4  # each point scores its own weights
    assert (p0 / "identification_curve.png").read_bytes()[:4] == b"\x89PNG"
    assert "curve" not in summary and not (out / "snapshots").exists()
    assert np.asarray(summary["block_r2"]).shape == (3, 3)
    assert summary["block_features"] == "state" and summary["imagination_features"] == "state"
    assert sorted(summary["by_features"]) == ["mode", "probs", "state"]
    assert summary["by_features"]["state"]["block_r2"] == summary["block_r2"]
    assert len(summary["imagination_r2_mean"]) == 5
    for name in (
        "block_r2.png",
        "block_r2_probs.json",
        "block_r2_mode.json",
        "imagination_r2.png",
        "plots/losses.png",
        "checkpoint.pt",
        "metrics.csv",
        "obs_normalizer.npz",
    ):
        assert (out / name).exists(), name
    fig3 = tmp_path / "fig3.png"
    titles, write_png = [], compenv.io.write_png

    def keep_title(fig, path):
        titles.append(fig.axes[0].get_title())
        return write_png(fig, path)

    monkeypatch.setattr(compenv.io, "write_png", keep_title)
    assert main(["summarize", str(out), str(p0), "--out", str(tmp_path / "summary.json"), "--figure", str(fig3)]) == 0
    assert fig3.read_bytes()[:4] == b"\x89PNG"
    assert titles == ["block R^2, factorized, process 1 (1 seed)"]  # its first factorized group has one run
    groups = json.loads((tmp_path / "summary.json").read_text())
    assert "curve" not in groups["factorized, process 1"]  # its run kept no snapshots
    assert groups["factorized"]["curve"]["diagonal_mean"]["mean"] == pytest.approx(curve["diagonal_mean"])
    table = (tmp_path / "summary.md").read_text()
    assert "| factorized, process 1 | state | 0 |" in table and "With probs features instead, factorized" in table
    # the same folder again without --resume is refused
    assert main(["identify", "--preset", "tiny", "--set", "encoder=mlp", "--out", str(out), "--no-progress"]) == 2
    assert main(["identify", "--preset", "tiny", "--set", "bogus=1", "--out", str(tmp_path / "x")]) == 2


def test_summaries_never_pool_runs_of_different_process_draws():
    from agents.wm3c.summarize import summarize

    def run(seed, draw=0, off=0.1):
        r = {"run": f"r{seed}", "factorized": True, "seed": seed, "steps": 10, "block_features": "state",
             "block_r2": np.eye(3).tolist(), "diagonal": [1.0, 1.0, 1.0], "diagonal_min": 1.0,
             "off_diagonal_mean": off, "off_diagonal_max": off, "imagination_r2_mean": [0.5, 0.4],
             "target_met": True}  # fmt: skip
        r["process_seed"] = draw
        return r

    out = summarize([run(0), run(1, 0, 0.3), run(0, 2, 0.5), run(1, 2, 0.7)])
    assert sorted(out) == ["factorized", "factorized, process 2"]
    assert out["factorized"]["process_seed"] == 0 and out["factorized, process 2"]["process_seed"] == 2
    assert out["factorized"]["off_diagonal_mean"]["mean"] == pytest.approx(0.2)
    assert out["factorized, process 2"]["off_diagonal_mean"]["mean"] == pytest.approx(0.6)


def test_summaries_keep_runs_of_different_configs_apart_and_name_what_differs(tmp_path):
    from agents.common import RunDirError
    from agents.wm3c.cli import main as wm3c
    from agents.wm3c.summarize import load_runs, summarize

    def run(folder, seed, off, **keys):
        cfg = load_wm3c_config("synthetic", {"seed": seed, **keys})
        r = {"run": folder, "factorized": True, "seed": seed, "process_seed": 0, "steps": 10, "block_features": "state",
             "block_r2": np.eye(3).tolist(), "diagonal": [1.0, 1.0, 1.0], "diagonal_min": 1.0,
             "off_diagonal_mean": off, "off_diagonal_max": off, "imagination_r2_mean": [0.5, 0.4],
             "target_met": True}  # fmt: skip
        path = tmp_path / folder
        path.mkdir()
        (path / "identification.json").write_text(json.dumps(r))  # a run from before the summary kept its config
        (path / "config.yaml").write_text(yaml.safe_dump(config_to_dict(cfg)))
        (path / "run.json").write_text(json.dumps({"agent": "wm3c"}))  # of the older layout: no format
        return path

    paths = [run("a", 0, 0.1), run("b", 1, 0.3), run("c", 0, 0.5, gate_init=1.0), run("d", 1, 0.7, gate_init=1.0)]
    for path, diag in ((paths[0], [0.1, 0.5]), (paths[1], [0.3, 0.9])):  # two runs with curves at the same steps
        r = json.loads((path / "identification.json").read_text())
        r["curve"] = {"steps": [0, 5], "diagonal_mean": diag, "off_diagonal_mean": [0.0, 0.1]}
        (path / "identification.json").write_text(json.dumps(r))
    paths.append(run("e", 2, 0.2, log_every=7))  # how often a run logs does not set it apart
    old = json.loads((paths[1] / "identification.json").read_text())  # a summary that kept its config,
    old["config"] = {k: v for k, v in load_wm3c_config("synthetic", {"seed": 1}).flat().items() if k != "actor_grad"}
    (paths[1] / "identification.json").write_text(json.dumps(old))  # from before actor_grad existed
    older = json.loads((paths[3] / "identification.json").read_text())
    del older["process_seed"]  # from before the key: of draw 0
    (paths[3] / "identification.json").write_text(json.dumps(older))
    with pytest.raises(RunDirError, match="wm3c migrate"):
        load_runs(paths)
    assert wm3c(["migrate", *map(str, paths)]) == 0  # each summary gets its run's config, complete
    out = summarize(load_runs(paths))
    assert sorted(out) == ["factorized, gate_init=0.0", "factorized, gate_init=1.0"]
    assert out["factorized, gate_init=0.0"]["seeds"] == [0, 1, 2]
    assert out["factorized, gate_init=0.0"]["off_diagonal_mean"]["mean"] == pytest.approx(0.2)
    assert out["factorized, gate_init=1.0"]["off_diagonal_mean"]["mean"] == pytest.approx(0.6)
    assert "curve" not in out["factorized, gate_init=0.0"]  # run e kept no snapshots: no curve for its group
    two = summarize(load_runs(paths[:2]))["factorized"]["curve"]
    assert two["steps"] == [0, 5] and two["diagonal_mean"]["mean"] == pytest.approx([0.2, 0.7])
    assert two["diagonal_mean"]["std"] == pytest.approx([0.1, 0.2])
    # one configuration: the variant's name alone
    assert sorted(summarize(load_runs(paths[:2]))) == ["factorized"]


@pytest.mark.slow
def test_pretrain_on_pixels_and_intervene_end_to_end(tmp_path):
    from agents.wm3c.cli import main

    out = tmp_path / "pix"
    args = ["pretrain", "--preset", "tiny", "--split", "wm3c", "--episodes", "2", "--set", "steps=4", "--out", str(out)]
    assert main([*args, "--no-progress"]) == 0
    episodes = np.load(out / "episodes.npz")
    assert episodes["obs"].shape == (2, 16, 16, 16, 3) and episodes["obs"].dtype == np.uint8
    assert list(episodes["tasks"]) == ["box-close", "bin-picking"]
    grid = tmp_path / "grid.png"
    assert main(["intervene", str(out), "box-close", "bin-picking", "--out", str(grid), "--context", "3"]) == 0
    assert grid.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["intervene", str(out), "box-close", "no-such-task"]) == 2


def test_mine_group_masks_hide_inputs_from_their_groups_only():
    torch.manual_seed(0)
    groups, dl, dx, r, n = 3, 2, 4, 5, 16
    x_mask, shared_mask = torch.ones(groups, dx), torch.ones(groups, r)
    x_mask[1, :2] = 0.0  # group 1 never sees x[..., :2]
    shared_mask[2, 3:] = 0.0  # group 2 never sees shared[:, 3:]
    plain = MINEGroup(groups, dl, dx, r, 8)
    masked = MINEGroup(groups, dl, dx, r, 8, x_mask=x_mask, shared_mask=shared_mask)
    masked.load_state_dict(plain.state_dict())  # the masks are not parameters: the same weights load
    label, x, shared, perm = (
        torch.randn(n, groups, dl),
        torch.randn(n, groups, dx),
        torch.randn(n, r),
        torch.randperm(n),
    )
    base = masked(label, x, shared, perm)[0]
    x2 = x.clone()
    x2[..., :2] += 1.0
    moved = masked(label, x2, shared, perm)[0] != base
    assert moved[:, [0, 2]].all() and not moved[:, 1].any()
    shared2 = shared.clone()
    shared2[:, 3:] += 1.0
    moved = masked(label, x, shared2, perm)[0] != base
    assert moved[:, [0, 1]].all() and not moved[:, 2].any()
    # where nothing is masked, the masked module computes what the plain one does
    ones = MINEGroup(groups, dl, dx, r, 8, x_mask=torch.ones(groups, dx), shared_mask=torch.ones(groups, r))
    ones.load_state_dict(plain.state_dict())
    for got, want in zip(ones(label, x, shared, perm), plain(label, x, shared, perm), strict=True):
        torch.testing.assert_close(got, want)
    with pytest.raises(ValueError, match=r"x_mask must have shape \(3, 4\), got \(3, 5\)"):
        MINEGroup(groups, dl, dx, r, 8, x_mask=torch.ones(groups, dx + 1))


STOCH_MAX = {"encoder": "mlp", "mine_features": "state", "mine_max_input": "stoch"}


@pytest.mark.parametrize(
    "preset, overrides",
    [("tiny", {**STOCH_MAX, "mine_past": True}), ("tiny", {**STOCH_MAX, "mine_past": False}), ("synthetic", {})],
    ids=["tiny-past", "tiny-no-past", "synthetic-as-is"],  # the synthetic preset reads the codes by itself
)
def test_stoch_max_input_keeps_every_deterministic_state_from_the_max_estimators(preset, overrides):
    model, cfg = _model(preset, **overrides)
    past = cfg.mine.mine_past
    _, _, extras = model.loss(_batch(model, b=4, t=6), step=0)
    label, x, shared, perm = extras["mine_inputs"]
    m, d = model.m, cfg.model.deter
    comp = d + model.stoch_dim * cfg.model.classes
    diag = [i * m + i for i in range(m)]
    off = [g for g in range(m * m) if g not in diag]
    base = model.mine(label, x, shared, perm)[0]
    x2 = x.clone()
    x2[..., :d] += 1.0  # every group's h_k
    moved = model.mine(label, x2, shared, perm)[0] != base
    assert not moved[:, diag].any() and moved[:, off].all()  # the min estimators still read h_j
    x3 = x.clone()
    x3[..., d:comp] += 1.0  # the one-hot codes
    assert (model.mine(label, x3, shared, perm)[0] != base)[:, diag].all()
    if past:
        shared2 = shared.clone()
        for j in range(m):
            shared2[:, j * comp : j * comp + d] += 1.0  # h_{t-1} of every component
        moved = model.mine(label, x, shared2, perm)[0] != base
        assert not moved[:, diag].any() and moved[:, off].all()
    # with `features`, every estimator reads the same features
    plain, _ = _model(preset, **{**overrides, "mine_features": "state", "mine_max_input": "features"})
    _, _, extras = plain.loss(_batch(plain, b=4, t=6), step=0)
    label, x, shared, perm = extras["mine_inputs"]
    x2 = x.clone()
    x2[..., :d] += 1.0
    assert (plain.mine(label, x2, shared, perm)[0] != plain.mine(label, x, shared, perm)[0]).all()


@pytest.mark.parametrize("features", ["probs", "sample"])
def test_stoch_max_input_needs_state_features(features):
    with pytest.raises(ConfigError, match=f"mine_max_input='stoch'.*mine_features='{features}'"):
        load_wm3c_config("tiny", {"mine_features": features, "mine_max_input": "stoch"})


def test_reference_floors_of_the_true_process_match_a_direct_computation():
    from agents.wm3c.identify import reference_scores
    from compenv import synthetic

    eval_ro = synthetic.rollouts("synthetic", "train", 48, 12, seed=1)
    test_ro = synthetic.rollouts("synthetic", "test", 48, 12, seed=2)
    process = synthetic.get_process(0)
    refs = reference_scores(process, eval_ro, test_ro, 4, fit_size=400, eval_size=200, seed=0)
    assert min(refs["true_vs_true"]["diagonal"]) > 0.98  # each true component predicts itself
    # step 1 of the oracle: the noise-free mean from the true start, whose R^2 computed directly is
    # 1 - (residual variance) / (variance of s_1), averaged over dims and then components
    pred = process.transition_mean(test_ro.latents[:, 0], test_ro.actions[:, 0], test_ro.token_ids)
    truth = test_ro.latents[:, 1]
    per_dim = 1 - ((truth - pred) ** 2).sum(0) / ((truth - truth.mean(0)) ** 2).sum(0)
    direct = per_dim.reshape(3, 2).mean(1).mean()
    assert refs["oracle_imagination"][0] == pytest.approx(direct, abs=0.05)
    assert len(refs["oracle_imagination"]) == len(refs["action_only_imagination"]) == 4
    # without the start state the true model explains less, most of all at the first step
    assert refs["action_only_imagination"][0] < refs["oracle_imagination"][0] - 0.2


@pytest.mark.slow
def test_heldout_identification_script_runs_its_grid_once_and_refuses_a_draw_without_assumption5(tmp_path):
    import subprocess
    import sys

    script = ROOT / "scripts" / "identify_heldout.sh"
    env = {**os.environ, "PRESET": "tiny", "DRAWS": "101", "SEEDS": "0", "VARIANTS": "wm3c", "PYTHON": sys.executable}
    out = tmp_path / "grid"
    done = subprocess.run(
        ["bash", str(script), str(out), "--set", "encoder=mlp"], env=env, capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr
    assert "1 runs to do" in done.stdout
    run = json.loads((out / "wm3c-p101-s0" / "identification.json").read_text())
    assert run["process_seed"] == 101 and run["curve"]["steps"] == [0, 20]  # snapshots: step 0, then the last update
    assert (out / "figure3-p101.png").exists() and "factorized, process 101" in json.loads(
        (out / "summary.json").read_text()
    )
    again = subprocess.run(
        ["bash", str(script), str(out), "--set", "encoder=mlp"], env=env, capture_output=True, text=True
    )
    assert again.returncode == 0 and "0 runs to do" in again.stdout  # a finished run is not run again
    bad = subprocess.run(
        ["bash", str(script), str(tmp_path / "bad")], env={**env, "DRAWS": "1"}, capture_output=True, text=True
    )
    assert bad.returncode != 0 and "process draw 1 fails assumption 5" in bad.stderr
    assert not (tmp_path / "bad" / "jobs.txt").exists()
