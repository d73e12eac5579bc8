"""WM3C MAE (``model.encoder: mae``): position embeddings, patches and masking by known answers, the
loss on hidden patches only, shapes through the world model, the decoupling of MAE and world model,
the frozen visual module of adaptation, and the compiled update."""

from __future__ import annotations

import copy
import json
import math

import pytest
import torch
import torch._dynamo.config as dynamo_config

from agents.common import ConfigError
from agents.wm3c.adapt import trainable_split
from agents.wm3c.compiled import compile_unavailable, setup_compile
from agents.wm3c.config import load_wm3c_config
from agents.wm3c.mae import MaskedAutoencoder, patchify, random_masking, sincos_position_embedding, unpatchify
from agents.wm3c.world_model import WorldModel

SMALL = ["batch_size=2", "batch_length=4", "horizon=3", "imag_starts=0", "mine_samples=8"]


def _model(overrides=(), preset="tiny-mae", seed=0):
    cfg = load_wm3c_config(preset, [*SMALL, *overrides])
    torch.manual_seed(seed)
    size = cfg.model.image_size
    return cfg, WorldModel(cfg, (size, size, 3), 4, 2, [3, 4])


def _batch(cfg, seed=0):
    gen = torch.Generator().manual_seed(seed)
    b, t, size = cfg.optim.batch_size, cfg.optim.batch_length, cfg.model.image_size
    is_first = torch.zeros(b, t)
    is_first[:, 0] = 1.0
    return {
        "obs": torch.randint(0, 256, (b, t, size, size, 3), generator=gen, dtype=torch.uint8),
        "prev_action": (torch.rand(b, t, 4, generator=gen) * 2 - 1) * (1 - is_first).unsqueeze(-1),
        "reward": torch.rand(b, t, generator=gen),
        "cont": torch.ones(b, t),
        "is_first": is_first,
        "task": torch.tensor([0, 1]),
        "tokens": torch.tensor([[0, 1], [2, 3]]),
    }


def _mae(**kwargs) -> MaskedAutoencoder:
    args = dict(image_size=16, channels=3, patch=4, dim=16, depth=1, heads=2, decoder_dim=16, decoder_depth=1,
                decoder_heads=2, mask_ratio=0.75)  # fmt: skip
    return MaskedAutoencoder(**{**args, **kwargs})


# ---------------------------------------------------------------------------------- known answers
def test_sincos_position_embedding_at_known_positions():
    emb = sincos_position_embedding(8, 3, extra=True)  # w = (1, 1e-2): 10000^(-k / 2), k = 0, 1
    assert emb.shape == (10, 8)
    w = torch.tensor([1.0, 0.01])

    def expected(row: int, col: int) -> torch.Tensor:
        return torch.cat([torch.sin(col * w), torch.cos(col * w), torch.sin(row * w), torch.cos(row * w)])

    torch.testing.assert_close(emb[0], torch.tensor([0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 1.0, 1.0]))  # (0, 0)
    torch.testing.assert_close(emb[5], expected(1, 2))  # row-major: token 5 of a 3x3 grid is (1, 2)
    torch.testing.assert_close(emb[7], expected(2, 1))
    torch.testing.assert_close(emb[9], expected(3, 3))  # the extra token beyond the grid
    with pytest.raises(ValueError, match="divisible by 4, got 6"):
        sincos_position_embedding(6, 2)


def test_patches_are_row_major_and_unpatchify_inverts_them():
    images = torch.arange(2 * 8 * 8 * 3, dtype=torch.float32).reshape(2, 8, 8, 3)
    patches = patchify(images, 4)
    assert patches.shape == (2, 4, 48)
    torch.testing.assert_close(patches[1, 1], images[1, 0:4, 4:8].reshape(-1))  # patch (0, 1)
    torch.testing.assert_close(patches[0, 2], images[0, 4:8, 0:4].reshape(-1))  # patch (1, 0)
    torch.testing.assert_close(unpatchify(patches, 4, 3), images)


def test_masking_keeps_exactly_the_unmasked_patches_at_the_exact_ratio_per_sample():
    torch.manual_seed(0)
    n, length = 64, 16
    keep, mask, restore = random_masking(n, length, 0.75)
    assert keep.shape == (n, 4) and mask.shape == restore.shape == (n, length)
    assert torch.equal(mask.sum(1), torch.full((n,), 12.0))  # 12 of 16 hidden in every sample
    assert torch.equal(mask.gather(1, keep), torch.zeros(n, 4))  # the kept are the unmasked
    kept_sets = {tuple(sorted(row.tolist())) for row in keep}
    assert len(kept_sets) > n // 2  # different per sample
    # restore puts [kept tokens, mask tokens] back in patch order: kept token j lands at index keep[:, j]
    tokens = torch.arange(length).expand(n, -1).float()
    kept_tokens = tokens.gather(1, keep)
    filled = torch.cat([kept_tokens, torch.full((n, length - 4), -1.0)], 1).gather(1, restore)
    assert torch.equal(filled == -1, mask.bool())
    assert torch.equal(filled[~mask.bool()], tokens[~mask.bool()])
    assert random_masking(3, 64, 0.75)[0].shape == (3, 16)


def test_the_loss_reads_the_masked_patches_only():
    mae = _mae()
    torch.manual_seed(1)
    target = torch.randn(2, 16, 16, 3)
    pred = torch.randn(2, 16, 48)
    _, mask, _ = random_masking(2, 16, 0.75)
    loss, _ = mae.reconstruction_loss(pred, target, mask)
    expected = ((pred - patchify(target, 4)) ** 2).mean(-1)[mask.bool()].mean()
    torch.testing.assert_close(loss, expected)
    hidden, shown = int(mask[0].argmax()), int((1 - mask[0]).argmax())

    def moved(patch: int) -> torch.Tensor:
        other = target.clone()
        row, col = divmod(patch, 4)
        other[0, row * 4 : row * 4 + 4, col * 4 : col * 4 + 4] += 1.0
        return mae.reconstruction_loss(pred, other, mask)[0]

    assert float(moved(shown)) == float(loss)  # an unmasked patch's target: no change
    assert float(moved(hidden)) != pytest.approx(float(loss), rel=1e-3)  # a masked one's: a change
    everything = _mae(loss_patches="all")
    assert float(everything.reconstruction_loss(pred, target, mask)[0]) == pytest.approx(
        float(((pred - patchify(target, 4)) ** 2).mean()), rel=1e-6
    )


def test_the_encoder_reads_only_the_kept_patches():
    """Without early convolutions each token is its own patch: the encoding of a masked frame does not
    move when a hidden patch's pixels do."""
    mae = _mae(early_conv=False)
    torch.manual_seed(2)
    frames = torch.randint(0, 256, (1, 16, 16, 3)).float()
    keep, mask, _ = random_masking(1, 16, 0.75)

    def encoded(x):
        tokens = mae.tokens(mae.normalize(x))
        return mae.encode(tokens.gather(1, keep.unsqueeze(-1).expand(-1, -1, mae.dim)))

    base = encoded(frames)
    hidden = int(mask[0].argmax())
    row, col = divmod(hidden, 4)
    other = frames.clone()
    other[0, row * 4 : row * 4 + 4, col * 4 : col * 4 + 4] = (
        255 - other[0, row * 4 : row * 4 + 4, col * 4 : col * 4 + 4]
    )
    torch.testing.assert_close(encoded(other), base)
    shown = int((1 - mask[0]).argmax())
    row, col = divmod(shown, 4)
    other[0, row * 4 : row * 4 + 4, col * 4 : col * 4 + 4] = 0.0
    assert not torch.allclose(encoded(other), base)


def test_the_masked_prediction_reads_only_the_kept_patches():
    mae = _mae(early_conv=False)
    frames = mae.normalize(torch.randint(0, 256, (1, 16, 16, 3), generator=torch.Generator().manual_seed(5)))

    def predicted(x):
        torch.manual_seed(6)  # the same mask each time
        return mae.masked_prediction(x)

    pred, _, mask = predicted(frames)
    hidden = [i for i in range(4) if mask[0, i]]  # hidden patches among the first four (seed 6 has some)
    shown = [i for i in range(16) if not mask[0, i]]
    assert hidden and shown

    def changed(patch: int) -> torch.Tensor:
        other = frames.clone()
        row, col = divmod(patch, 4)
        other[0, row * 4 : row * 4 + 4, col * 4 : col * 4 + 4] += 3.0
        return predicted(other)[0]

    torch.testing.assert_close(changed(hidden[0]), pred)
    assert not torch.allclose(changed(shown[0]), pred)


def test_a_gradient_step_lowers_the_reconstruction_loss_on_a_fixed_batch():
    mae = _mae(reward=False)
    frames = torch.randint(0, 256, (8, 16, 16, 3), generator=torch.Generator().manual_seed(3))
    opt = torch.optim.AdamW(mae.parameters(), lr=3e-3)

    def loss():
        torch.manual_seed(4)  # the same masks each time
        return mae.loss(frames)[0]

    before = float(loss().detach())
    for _ in range(5):
        opt.zero_grad()
        loss().backward()
        opt.step()
    assert float(loss().detach()) < 0.9 * before


# ---------------------------------------------------------------------------------- the world model
def test_shapes_through_the_world_model_and_the_decoded_frames():
    cfg, model = _model()
    batch = _batch(cfg)
    grid = cfg.model.image_size // cfg.model.mae_patch  # 4
    feats = model.visual_features(batch["obs"])
    assert feats.shape == (2, 4, 1 + grid * grid, cfg.model.mae_dim) and not feats.requires_grad
    assert model.embed(batch["obs"]).shape == (2, 4, cfg.model.vit_dim)
    post, _ = model.observe(batch["obs"], batch["prev_action"], batch["is_first"], batch["tokens"])
    heads, _ = model.features(post, batch["task"], batch["tokens"])
    assert model.obs_decoder(heads["obs"]).shape == feats.shape
    out = model.decode(post, batch["task"])
    assert out["obs"].shape == (2, 4, 16, 16, 3) and out["obs"].dtype == torch.uint8
    assert model.mae.render(feats).shape == (2, 4, 16, 16, 3)
    total, metrics, extras = model.loss(batch)
    assert {"mae/recon", "mae/reward", "loss/obs"} <= metrics.keys() and extras["mae_loss"].requires_grad
    assert math.isfinite(float(total))


def test_the_world_models_loss_never_reaches_the_mae_and_the_maes_reaches_only_it():
    cfg, model = _model()
    total, _, extras = model.loss(_batch(cfg))
    total.backward(retain_graph=True)
    assert all(p.grad is None for p in model.mae.parameters())
    assert model.encoder.embed.weight.grad is not None and model.post_out.weight.grad is not None
    model.zero_grad(set_to_none=True)
    extras["mae_loss"].backward()
    assert all(p.grad is None for p in model.world_model_parameters())
    assert all(p.grad is not None for p in model.mae.parameters())


def test_an_update_trains_the_mae_with_its_own_optimizer_and_warmup():
    cfg, model = _model(["mae_warmup=4", "mae_lr=1e-3"])
    opts = model.make_optimizers()
    assert set(opts) == {"model", "mine", "mae"}
    assert {id(p) for p in opts["mae"].param_groups[0]["params"]} == {id(p) for p in model.mae.parameters()}
    before = copy.deepcopy(model.mae.state_dict())
    metrics = model.update(_batch(cfg), opts)
    assert opts["mae"].param_groups[0]["lr"] == pytest.approx(1e-3 / 4)  # the first of 4 warmup updates
    assert metrics["grad/mae_norm"] > 0 and "mae/recon" in metrics
    assert any(not torch.equal(before[k], v) for k, v in model.mae.state_dict().items())


def test_mae_only_updates_move_the_mae_and_nothing_of_the_world_model():
    cfg, model = _model(["mae_warmup=10", "mae_lr=1e-3"])
    opts = model.make_optimizers()
    world = copy.deepcopy({n: p.detach().clone() for n, p in model.named_parameters() if not n.startswith("mae.")})
    mae = copy.deepcopy(model.mae.state_dict())
    metrics = model.mae_update(_batch(cfg), opts, mae_step=3)
    assert opts["mae"].param_groups[0]["lr"] == pytest.approx(1e-3 * 4 / 10)  # its 4th warmup update
    assert metrics["grad/mae_norm"] > 0 and metrics["mae/recon"] > 0
    assert any(not torch.equal(mae[k], v) for k, v in model.mae.state_dict().items())
    assert all(torch.equal(world[n], p) for n, p in model.named_parameters() if not n.startswith("mae."))
    assert int(model.step) == 0 and not opts["model"].state  # the world model's optimizer never stepped
    for p in model.mae.parameters():
        p.requires_grad_(False)
    with pytest.raises(ValueError, match="mae_update needs encoder mae with a trainable MAE"):
        model.mae_update(_batch(cfg), opts, mae_step=0)


def test_the_warmup_of_the_first_update_counts_the_mae_only_updates():
    cfg, model = _model(["mae_warmup=10", "mae_lr=1e-3", "mae_pretrain_updates=4"])
    opts = model.make_optimizers()
    model.update(_batch(cfg), opts)
    assert opts["mae"].param_groups[0]["lr"] == pytest.approx(1e-3 * 5 / 10)


def test_the_mae_trains_on_its_own_batch_of_mae_batch_frames():
    cfg, model = _model(["mae_batch=5"])
    batch = _batch(cfg)
    frames = torch.randint(0, 256, (5, 16, 16, 3), dtype=torch.uint8)
    batch.update({"mae_obs": frames, "mae_reward": torch.rand(5)})
    seen = []
    loss = model.mae.loss
    model.mae.loss = lambda obs, reward: seen.append(obs) or loss(obs, reward)
    model.update(batch, model.make_optimizers())
    assert len(seen) == 1 and seen[0] is frames
    del batch["mae_obs"]
    model.update(batch, model.make_optimizers())  # without its own frames: the world model's batch
    assert seen[1].shape[0] == cfg.optim.batch_size * cfg.optim.batch_length


def test_fit_runs_the_mae_only_updates_first_on_batches_of_mae_batch_frames(tmp_path):
    from agents.wm3c.fit import RESUMABLE_KEYS, Sequences, create_run, fit

    cfg, model = _model(["mae_pretrain_updates=3", "mae_batch=5", "steps=2", "log_every=1", "checkpoint_every=1"])
    e, t = 3, 6
    data = Sequences(
        obs=torch.randint(0, 256, (e, t, 16, 16, 3), dtype=torch.uint8),
        prev_action=torch.zeros(e, t, 4),
        reward=torch.rand(e, t),
        cont=torch.ones(e, t),
        task=torch.tensor([0, 1, 0]),
        tokens=torch.tensor([[0, 1], [2, 3], [0, 1]]),
    )
    calls = []  # (the world model's step, frames) of every MAE loss
    loss = model.mae.loss
    model.mae.loss = lambda obs, reward: calls.append((int(model.step), obs.shape[0])) or loss(obs, reward)
    run = create_run(tmp_path / "run", cfg, False, RESUMABLE_KEYS)
    fit(model, data, cfg, run, progress=False)
    assert calls == [(0, 5)] * 4 + [(1, 5)]  # 3 MAE-only updates, then one with each world-model update
    rows = [r for r in run.metrics() if "mae_pretrain/updates" in r]
    assert len(rows) == 1 and rows[0]["step"] == 0 and rows[0]["mae_pretrain/updates"] == 3
    calls.clear()
    cfg = load_wm3c_config("tiny-mae", [*SMALL, "mae_pretrain_updates=3", "mae_batch=5", "steps=3"])
    fit(model, data, cfg, create_run(tmp_path / "run", cfg, True, RESUMABLE_KEYS), resume=True, progress=False)
    assert calls == [(2, 5)]  # a resumed run does not repeat them


def test_the_mae_schedule_keys_are_checked_and_old_configs_run_without_them():
    from agents.wm3c.config import ADDED_KEYS

    for key in ("mae_pretrain_updates", "mae_batch"):
        with pytest.raises(ConfigError, match=f"optim.{key} must be >= 0, got -1"):
            load_wm3c_config("tiny-mae", [f"{key}=-1"])
        assert ADDED_KEYS[key] == 0
    o = load_wm3c_config("paper-mae").optim
    assert (o.mae_pretrain_updates, o.mae_batch) == (5000, 1024)  # MWM configs.yaml:20,28 (32 x 32 frames)
    o = load_wm3c_config("small-mae").optim
    assert (o.mae_pretrain_updates, o.mae_batch, o.mae_warmup) == (1000, 256, 500)


def test_the_mae_batch_is_drawn_as_windows_of_mae_batch_length_steps():
    from agents.wm3c.fit import mae_frames

    cfg, model = _model(["mae_batch=8", "mae_batch_length=4"])
    asked = []

    def sample(batch: int, length: int) -> dict[str, torch.Tensor]:
        asked.append((batch, length))  # frame (b, t) holds the number 10 b + t in every pixel
        ids = (10 * torch.arange(batch)[:, None] + torch.arange(length)[None]).to(torch.uint8)
        return {"obs": ids[..., None, None, None].expand(batch, length, 16, 16, 3), "reward": ids.float()}

    frames = mae_frames(model, sample, cfg)
    assert asked == [(2, 4)]  # 8 frames as 2 windows of 4 steps, MWM's way
    assert frames["mae_obs"].shape == (8, 16, 16, 3)
    assert frames["mae_obs"][:, 0, 0, 0].tolist() == [0, 1, 2, 3, 10, 11, 12, 13]  # each window in order
    assert frames["mae_reward"].tolist() == [0, 1, 2, 3, 10, 11, 12, 13]
    cfg1, model1 = _model(["mae_batch=8"])
    asked.clear()
    assert mae_frames(model1, sample, cfg1)["mae_obs"].shape[0] == 8 and asked == [(8, 1)]  # single frames
    with pytest.raises(ConfigError, match=r"optim.mae_batch \(6\) must be a multiple of optim.mae_batch_length \(4\)"):
        load_wm3c_config("tiny-mae", ["mae_batch=6", "mae_batch_length=4"])
    from agents.wm3c.config import ADDED_KEYS

    assert ADDED_KEYS["mae_batch_length"] == 1  # older runs drew single frames
    assert load_wm3c_config("paper-mae").optim.mae_batch_length == 32  # MWM configs.yaml:28


def test_dynamics_only_adaptation_freezes_the_mae_by_name():
    _, model = _model()
    trained, frozen = trainable_split(model, full=False)
    mae_names = [n for n, _ in model.named_parameters() if n.startswith("mae.")]
    assert mae_names and set(mae_names) <= set(frozen)
    assert all(n in frozen for n, _ in model.named_parameters() if n.startswith(("encoder.", "obs_decoder.")))
    assert any(n.startswith("post_") for n in trained)
    _, vit = _model(["adapt_vit=true"])
    trained, frozen = trainable_split(vit, full=False)
    assert set(mae_names) <= set(frozen) and any(n.startswith("encoder.") for n in trained)
    assert set(mae_names) <= set(trainable_split(model, full=True)[0])
    for p in model.mae.parameters():
        p.requires_grad_(False)
    assert (
        "mae" not in model.make_optimizers()
        and "mae_loss" not in model.loss(_batch(load_wm3c_config("tiny-mae", SMALL)))[2]
    )


def test_the_mae_stays_frozen_whatever_the_adapted_prefixes_say(monkeypatch):
    from agents.wm3c import adapt

    monkeypatch.setattr(adapt, "ADAPTED_PREFIXES", (*adapt.ADAPTED_PREFIXES, "mae.", "encoder."))
    _, model = _model()
    trained, frozen = trainable_split(model, full=False)
    assert any(n.startswith("encoder.") for n in trained)  # the patched prefixes are read
    assert not [n for n in trained if n.startswith("mae.")]


def test_mae_config_errors_name_the_value():
    with pytest.raises(ConfigError, match="mae_patch must divide image_size 16, got 3"):
        load_wm3c_config("tiny-mae", ["mae_patch=3", "mae_early_conv=false"])
    with pytest.raises(ConfigError, match="power of two >= 2 with mae_early_conv.*got 6"):
        load_wm3c_config("tiny-mae", ["image_size=24", "mae_patch=6"])
    with pytest.raises(ConfigError, match="mae_dim must be a multiple of 4.*mae_heads \\(3\\), got 32"):
        load_wm3c_config("tiny-mae", ["mae_heads=3"])
    with pytest.raises(ConfigError, match="hides every one of the 4 patches"):
        load_wm3c_config("tiny-mae", ["mae_patch=8", "mae_mask_ratio=0.8"])
    with pytest.raises(ConfigError, match=r"mae_mask_ratio must be in \[0, 1\), got 1.0"):
        load_wm3c_config("tiny-mae", ["mae_mask_ratio=1.0"])


def test_presets_follow_the_papers_table():
    m = load_wm3c_config("paper-mae").model
    encoder = (m.mae_patch, m.mae_dim, m.mae_depth, m.mae_heads, m.mae_mask_ratio)
    decoder = (m.mae_decoder_dim, m.mae_decoder_depth, m.mae_decoder_heads, m.mae_early_conv)
    assert (encoder, decoder, (m.vit_dim, m.vit_depth, m.vit_heads)) == (
        (8, 256, 4, 4, 0.75),
        (256, 3, 4, True),
        (128, 2, 4),
    )
    assert m.image_size // m.mae_patch == 8  # the ViTs' image size: the MAE's grid
    paper = load_wm3c_config("paper")
    assert (m.deter, m.stoch, m.classes) == (paper.model.deter, paper.model.stoch, paper.model.classes)
    for preset in ("small-mae", "tiny-mae"):
        assert load_wm3c_config(preset).model.encoder == "mae"


# ---------------------------------------------------------------------------------- compiled
@pytest.fixture
def compile_enabled():
    with dynamo_config.patch(disable=False):
        if compile_unavailable("cpu") is not None:
            pytest.skip(f"torch.compile cannot run here: {compile_unavailable('cpu')}")
        yield


def test_the_compiled_mae_update_gives_the_eager_losses_and_gradients(compile_enabled):
    cfg, model = _model()
    model.step.fill_(10**6)  # every loss term on
    eager = copy.deepcopy(model)
    report = setup_compile("on", "cpu", [model])
    assert report.active and model.compiled == "cpu"
    runs = []
    for m in (model, eager):
        torch.manual_seed(0)
        opts = m.make_optimizers()
        out = []
        for seed in range(2):
            metrics = m.update(_batch(cfg, seed), opts)
            out.append((metrics, {n: p.grad.clone() for n, p in m.named_parameters() if p.grad is not None}))
        runs.append(out)
    for (c_metrics, c_grads), (e_metrics, e_grads) in zip(*runs, strict=True):
        assert c_metrics.keys() == e_metrics.keys() and "mae/recon" in e_metrics
        for key, value in e_metrics.items():  # float32 kernels fused differently: 1e-4 relative
            assert c_metrics[key] == pytest.approx(value, rel=1e-4, abs=1e-5), key
        assert c_grads.keys() == e_grads.keys() and any(n.startswith("mae.") for n in e_grads)
        for name, grad in e_grads.items():
            if name.startswith(
                "mine."
            ):  # the estimators' own steps: tests/agents/wm3c/test_wm3c_compile.py checks them
                continue
            scale = float(grad.abs().max())
            torch.testing.assert_close(c_grads[name], grad, rtol=0, atol=1e-3 * scale + 1e-6, msg=name)


# ---------------------------------------------------------------------------------- the commands
def test_the_mae_switch_runs_train_adapt_pretrain_intervene_and_identify(tmp_path, capsys):
    """A smoke run of each command at ``tiny-mae`` on 16x16 pixels (episodes of 62 steps)."""
    from agents.wm3c.cli import main

    run = tmp_path / "train"
    env = ["--env", "size=16", "--env", "action_repeat=8"]
    sets = ["--set", "prefill=16", "--set", "eval_every=0", "--set", "log_every=16", "--set", "checkpoint_every=32"]
    sets += ["--set", "mae_pretrain_updates=2", "--set", "mae_batch=6"]
    args = ["train", "--preset", "tiny-mae", "--tasks", "box-close,bin-picking", *env, *sets, "--no-progress"]
    assert main([*args, "--steps", "128", "--out", str(run)]) == 0  # two episodes of 62 steps, then 1 update
    payload = torch.load(run / "checkpoint.pt", weights_only=True)
    assert payload["config"]["model"]["encoder"] == "mae" and "mae" in payload["optimizers"]
    assert main([*args, "--steps", "144", "--out", str(run), "--resume"]) == 0
    assert "144 env steps" in capsys.readouterr().out
    pre = [r for r in map(json.loads, (run / "metrics.jsonl").read_text().splitlines()) if "mae_pretrain/updates" in r]
    assert [r["mae_pretrain/updates"] for r in pre] == [2]  # once, after the prefill; not again on resume
    adapt = ["adapt", "--checkpoint", str(run), "--task", "faucet-close", "--steps", "16", "--budgets", "0", "16"]
    assert main([*adapt, "--episodes", "1", "--out", str(tmp_path / "adapt")]) == 0
    assert (tmp_path / "adapt" / "adaptation.json").exists()
    grid = tmp_path / "grid.png"
    assert main(["intervene", str(run), "box-close", "bin-picking", "--out", str(grid), "--context", "3"]) == 0
    assert grid.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    pre = tmp_path / "pretrain"
    pretrain = ["pretrain", "--preset", "tiny-mae", "--episodes", "2", "--set", "steps=4", "--set", "episode_length=8"]
    assert main([*pretrain, "--out", str(pre), "--no-progress"]) == 0
    assert "mae/recon" in (pre / "metrics.jsonl").read_text()
    assert main(["intervene", str(pre), "box-close", "bin-picking", "--out", str(tmp_path / "g2.png")]) == 0
    capsys.readouterr()
    assert main(["identify", "--preset", "tiny-mae", "--out", str(tmp_path / "identify"), "--no-progress"]) == 2
    assert (
        "CompSynth observations are vectors: identify needs encoder auto or mlp, got 'mae'" in capsys.readouterr().err
    )
