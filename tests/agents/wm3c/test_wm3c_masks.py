"""The gated masks reach the scheduled sparsity: the closed fraction follows the cosine threshold.

:mod:`agents.wm3c.masks` says where the gates start and how fast they move (``gate_init`` 0,
``b_gate`` at its own ``gate_lr``); these tests train a small world model on CompSynth episodes and
check the ratio against the threshold, and that a config without the keys keeps the gates at 1.0 and
the model's lr.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

import compenv
from agents.common import ConfigError
from agents.wm3c import WorldModel, load_wm3c_config
from agents.wm3c.config import ADDED_KEYS, wm3c_config_from_dict
from agents.wm3c.fit import sample_batch
from agents.wm3c.identify import rollouts_to_sequences
from agents.wm3c.masks import cosine_schedule
from compenv import synthetic

#: the control preset at a fraction of its size, MI off (it does not touch the masks), a short warmup
SMALL = ["deter=8", "hidden=32", "units=32", "batch_size=8", "batch_length=10", "mutual_information=false"]
WARMUP, UPDATES = 100, 150


def _compsynth_model(overrides):
    cfg = load_wm3c_config("control", [*SMALL, f"sparsity_warmup={WARMUP}", *overrides])
    split = compenv.load_split("synthetic")
    tasks = [t.name for t in split.tasks("train")]
    ro = synthetic.rollouts("synthetic", "train", episodes=24, length=20, seed=0)
    data = rollouts_to_sequences(ro, {name: i for i, name in enumerate(tasks)}, 3)
    torch.manual_seed(0)
    model = WorldModel(cfg, (6,), 3, len(tasks), compenv.get_family(split.family).nvec.tolist())
    return model, data, cfg


def _train(overrides=(), updates=UPDATES):
    """Every update's metrics of a small world model trained on CompSynth episodes."""
    model, data, cfg = _compsynth_model(list(overrides))
    opts, rng = model.make_optimizers(), np.random.default_rng(0)
    return [model.update(sample_batch(data, 8, 10, rng), opts) for _ in range(updates)], cfg


def _window(log, end, width=10):
    """Mean closed fraction (over the three masks) and mean threshold of updates ``end - width .. end - 1``."""
    rows = log[end - width : end]
    ratio = np.mean([[m[f"mask/{k}_ratio"] for k in ("obs", "reward", "cont")] for m in rows])
    return float(ratio), float(np.mean([m["mask/threshold"] for m in rows]))


@pytest.mark.slow
def test_the_closed_fraction_follows_the_cosine_threshold():
    torch.set_num_threads(1)
    log, cfg = _train()
    assert cfg.sparsity.gate_init == 0.0 and cfg.sparsity.gate_lr == 1e-3  # the presets' gates
    # the logged threshold is the paper's cosine schedule at each update (0-based: update i logs step i)
    for i in (0, 30, 60, 99, 149):
        assert log[i]["mask/threshold"] == pytest.approx(cosine_schedule(i, WARMUP, 0.0, 0.25))
    mid_ratio, mid_threshold = _window(log, 55)  # the warmup's middle: the threshold rises at its steepest
    end_ratio, end_threshold = _window(log, UPDATES)  # the warmup is over: 0.25
    assert mid_threshold == pytest.approx(0.123, abs=1e-3) and end_threshold == 0.25
    # near the threshold at both points, neither open nor all closed (measured: 0.121 and 0.270; the
    # older gates, gate_init=1.0 gate_lr=null: 0.0 and 0.0; gate_init=0.0 at the model's lr: 0.090
    # and 0.274, lagging while the threshold rises fastest)
    assert mid_ratio == pytest.approx(mid_threshold, abs=0.02), (mid_ratio, mid_threshold)
    assert end_ratio == pytest.approx(end_threshold, abs=0.05), (end_ratio, end_threshold)
    # the penalty switches itself: on while the ratio is below the threshold, off above it
    on = [m["loss/spar"] > 0 for m in log[10:]]
    assert 0.1 < np.mean(on) < 0.9, np.mean(on)
    assert log[-1]["mask/obs_gate"] < -0.01  # the gates moved below 0, where |h| starts to close them


def test_the_gates_are_a_parameter_group_of_their_own_at_gate_lr():
    """Adam's first step moves every parameter with a gradient by its lr (m / sqrt(v) = sign(g))."""
    for gate_lr, groups in ((1e-3, 2), (None, 1)):
        model, data, cfg = _compsynth_model([f"gate_lr={'null' if gate_lr is None else gate_lr}", "lr=3e-4"])
        opt = model.make_optimizers()["model"]
        assert len(opt.param_groups) == groups
        gates = [model.masks[k].b_gate for k in ("obs", "reward", "cont")]
        if groups == 2:
            assert {id(p) for p in opt.param_groups[1]["params"]} == {id(p) for p in gates}
        before = [g.detach().clone() for g in gates]
        weight = model.post_embed.weight.detach().clone()
        model.update(sample_batch(data, 8, 10, np.random.default_rng(0)), {"model": opt})
        want = gate_lr if gate_lr is not None else 3e-4  # None: the model's lr
        # the obs gates all get a gradient on the first update (the zero-initialized output layers of
        # the reward and continuation heads pass none back yet); a moved gate moves by its group's lr
        obs_step = (gates[0].detach() - before[0]).abs()
        torch.testing.assert_close(obs_step, torch.full_like(obs_step, want), rtol=1e-3, atol=0)
        step = torch.cat([(g.detach() - b).abs() for g, b in zip(gates, before, strict=True)])
        moved = step[step > 0]
        torch.testing.assert_close(moved, torch.full_like(moved, want), rtol=1e-3, atol=0)
        delta = (model.post_embed.weight.detach() - weight).abs()  # the rest: at the model's lr
        assert delta.max().item() == pytest.approx(3e-4, rel=1e-3)


def test_configs_without_the_gate_keys_keep_the_older_gates_and_stamp():
    from agents.wm3c.agent import WM3CAgent
    from agents.wm3c.behavior import Behavior

    flat = load_wm3c_config("tiny", ["encoder=mlp"]).flat()
    for key in ADDED_KEYS:
        del flat[key]  # a config written before the keys
    old = wm3c_config_from_dict(flat)
    assert (old.sparsity.gate_init, old.sparsity.gate_lr) == (1.0, None)
    torch.manual_seed(0)
    model = WorldModel(old, (6,), 3, 5, [3, 3, 3])
    assert all(torch.all(model.masks[k].b_gate == 1.0) for k in ("obs", "reward", "cont"))
    new = load_wm3c_config("tiny", ["encoder=mlp"])

    def stamp(cfg):
        torch.manual_seed(0)
        wm = WorldModel(cfg, (6,), 3, 5, [3, 3, 3])
        return WM3CAgent(wm, Behavior(cfg, wm, discrete=True), cfg, [f"t{i}" for i in range(5)], "synthetic").describe()

    assert "gate_" not in stamp(old)  # as older versions stamped it
    assert stamp(new).endswith(", gate_init=0.0, gate_lr=0.001, zero_shot=map)")
    assert stamp(old) == stamp(new.replace(gate_init=1.0, gate_lr=None))  # the same behaviour, one stamp


def test_bad_gate_values_are_errors_naming_them():
    with pytest.raises(ConfigError, match=r"sparsity\.gate_lr must be > 0 \(or null: optim\.lr\), got 0\.0"):
        load_wm3c_config("tiny", ["gate_lr=0"])
    with pytest.raises(ConfigError, match=r"sparsity\.gate_init must be a finite number, got nan"):
        load_wm3c_config("tiny", ["gate_init=.nan"])
