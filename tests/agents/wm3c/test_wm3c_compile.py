"""torch.compile of WM3C's update: compiled and eager agree, and the switch falls back cleanly.

The suite runs with torch.compile disabled (``conftest.py``); the tests here turn it on. The compiled
graphs are the smallest that exercise every compiled step (the ``tiny`` preset on CompSynth vectors,
a batch of 2 x 4, horizon 3): inductor's cache keeps them between the tests and between runs.
"""

from __future__ import annotations

import copy
import json

import pytest
import torch
import torch._dynamo.config as dynamo_config

import compenv
from agents.wm3c import compiled as compiled_mod
from agents.wm3c.cli import main as wm3c_main
from agents.wm3c.compiled import compile_unavailable, setup_compile
from agents.wm3c.config import load_wm3c_config
from agents.wm3c.loop import build_agent_parts

SMALL = ["encoder=mlp", "batch_size=2", "batch_length=4", "horizon=3", "imag_starts=0", "mine_samples=8"]


@pytest.fixture
def compile_enabled():
    with dynamo_config.patch(disable=False):
        if compile_unavailable("cpu") is not None:
            pytest.skip(f"torch.compile cannot run here: {compile_unavailable('cpu')}")
        yield


def _parts(overrides=(), task="synth-000", **env_kwargs):
    cfg = load_wm3c_config("tiny", [*SMALL, *overrides])
    env = compenv.make(task, **env_kwargs)
    try:
        torch.manual_seed(0)
        model, behavior = build_agent_parts(cfg, env.observation_space, env.action_space, 2, env.unwrapped.task.family)
    finally:
        env.close()
    model.step.fill_(10**6)  # every loss term on: MI bounds, sparsity, the estimators' steps
    return cfg, model, behavior


def _batch(model, cfg, discrete: bool, seed=0):
    gen = torch.Generator().manual_seed(seed)
    b, t = cfg.optim.batch_size, cfg.optim.batch_length
    is_first = torch.zeros(b, t)
    is_first[:, 0] = 1.0
    is_first[1, 2] = 1.0  # an episode starting inside the sequence
    if discrete:
        actions = torch.nn.functional.one_hot(torch.randint(model.action_dim, (b, t), generator=gen), model.action_dim)
    else:
        actions = torch.rand(b, t, model.action_dim, generator=gen) * 2 - 1
    return {
        "obs": torch.randn(b, t, *model.obs_shape, generator=gen),
        "prev_action": actions.float() * (1 - is_first).unsqueeze(-1),
        "reward": torch.randn(b, t, generator=gen),
        "cont": torch.ones(b, t),
        "is_first": is_first,
        "task": torch.tensor([0, 1]),
        "tokens": torch.randint(2, (b, model.m), generator=gen),
    }


def _updates(model, behavior, batches, seed=0):
    """World-model and behaviour updates on ``batches``: the metrics and gradients of each."""
    torch.manual_seed(seed)
    opts = {**model.make_optimizers(), **behavior.make_optimizers()}
    out = []
    for batch in batches:
        extras: dict = {}
        metrics = model.update(batch, opts, extras_out=extras)
        metrics.update(behavior.update(model, extras["post"], batch, opts))
        grads = {
            f"{owner}.{name}": p.grad.clone()
            for owner, module in (("model", model), ("behavior", behavior))
            for name, p in module.named_parameters()
            if p.grad is not None
        }
        out.append((metrics, grads))
    return out


@pytest.mark.parametrize(
    "overrides, env",
    [
        ([], {}),  # WM3C, discrete actions, REINFORCE, the older recipe
        (  # the baseline, Box actions backpropagated through the dynamics, the recipe keys that change the graph
            [
                "actor_grad=dynamics",
                "factorized=false",
                "action_bound=rescale",
                "actor_detach_input=true",
                "initial_state=learned",
                "return_norm=per_task",
                "critic_replay=1.0",
            ],
            {"task": "button-press", "obs_mode": "state"},
        ),
    ],
    ids=["wm3c-reinforce", "dreamerv3-dynamics-box"],
)
@pytest.mark.slow
def test_compiled_updates_give_the_eager_losses_and_gradients(compile_enabled, overrides, env):
    cfg, model, behavior = _parts(overrides, **env)
    # three updates: a short training run
    batches = [_batch(model, cfg, behavior.actor.discrete, seed) for seed in range(3)]
    eager_model, eager_behavior = copy.deepcopy(model), copy.deepcopy(behavior)
    report = setup_compile("on", "cpu", [model, behavior])
    assert report.active and model.compiled == behavior.compiled == "cpu"
    compiled_runs = _updates(model, behavior, batches)
    eager_runs = _updates(eager_model, eager_behavior, batches)
    assert not eager_model.compiled
    # float32 kernels fused and ordered differently: every metric to 1e-4 relative, every gradient to
    # 1e-3 of its own largest entry (the MINE estimators' differ most, after their own steps), over
    # three updates
    for (c_metrics, c_grads), (e_metrics, e_grads) in zip(compiled_runs, eager_runs, strict=True):
        assert c_metrics.keys() == e_metrics.keys()
        for key, value in e_metrics.items():
            assert c_metrics[key] == pytest.approx(value, rel=1e-4, abs=1e-5), key
        assert c_grads.keys() == e_grads.keys() and len(e_grads) > 20
        for name, grad in e_grads.items():
            scale = float(grad.abs().max())
            torch.testing.assert_close(
                c_grads[name], grad, rtol=0, atol=1e-3 * scale + 1e-6, msg=lambda m, n=name: f"{n}: {m}"
            )
    # the parameters after Adam's steps: a step is about lr whatever the gradient's size, so an entry
    # whose gradient is near 0 may step the other way; bound: 2 lr per step taken
    for (name, p), q in zip(model.named_parameters(), eager_model.parameters(), strict=True):
        mine = name.startswith("mine.")
        bound = 2 * len(batches) * (cfg.mine.mine_lr * cfg.mine.mine_updates if mine else cfg.optim.lr)
        torch.testing.assert_close(p, q, rtol=1e-4, atol=bound, msg=lambda m, n=name: f"{n}: {m}")


def test_auto_falls_back_to_eager_with_one_line_and_on_fails(monkeypatch, capsys):
    _, model, behavior = _parts()
    monkeypatch.setattr(compiled_mod, "compile_unavailable", lambda device: "no C++ compiler found (test)")
    report = setup_compile("auto", "cuda", [model, behavior])
    out = capsys.readouterr().out
    assert out == "wm3c: running eagerly (no torch.compile): no C++ compiler found (test)\n"
    assert not report.active and report["reason"] == "no C++ compiler found (test)"
    assert model.compiled is False and behavior.compiled is False
    cpu = setup_compile("auto", "cpu", [model, behavior])  # auto compiles on CUDA only, even where it could here
    assert not cpu.active and "--compile auto compiles on CUDA only" in capsys.readouterr().out
    with pytest.raises(ValueError, match="--compile on, but torch.compile cannot run here: no C"):
        setup_compile("on", "cpu", [model])
    off = setup_compile("off", "cpu", [model])
    assert not off.active and capsys.readouterr().out == ""
    with pytest.raises(ValueError, match="--compile must be one of auto, on, off, cudagraphs, got 'yes'"):
        setup_compile("yes", "cpu", [model])
    with pytest.raises(ValueError, match="--compile cudagraphs needs a CUDA device, got device 'cpu'"):
        setup_compile("cudagraphs", "cpu", [model])


@dynamo_config.patch(disable=False)
def test_compile_unavailable_names_what_is_missing(monkeypatch):
    monkeypatch.delenv("CXX", raising=False)
    monkeypatch.setattr(compiled_mod.shutil, "which", lambda name: None)
    assert compile_unavailable("cpu") == "no C++ compiler found (g++, c++ or clang++ on PATH, or $CXX)"
    monkeypatch.setattr(compiled_mod.shutil, "which", lambda name: "/usr/bin/g++")
    monkeypatch.setattr(compiled_mod.sysconfig, "get_paths", lambda: {"include": "/nonexistent"})
    assert "Python's C headers are missing (/nonexistent/Python.h" in compile_unavailable("cpu")
    with dynamo_config.patch(disable=True):
        assert compile_unavailable("cpu") == "torch.compile is disabled (TORCH_COMPILE_DISABLE=1)"


def test_train_stamps_the_compile_switch_and_threads_in_run_json(tmp_path, capsys):
    out = tmp_path / "run"
    args = ["train", "--split", "synthetic", "--tasks", "synth-000", "--preset", "tiny", "--steps", "40",
            "--set", "encoder=mlp", "--set", "prefill=20", "--set", "eval_every=0", "--set", "log_every=20",
            "--threads", "2", "--out", str(out), "--no-progress"]  # fmt: skip
    assert wm3c_main(args) == 0  # --compile auto on a CPU: eager, one line
    assert "wm3c: running eagerly (no torch.compile): --compile auto compiles on CUDA only" in capsys.readouterr().out
    speed = json.loads((out / "run.json").read_text())["speed"]
    assert speed["requested"] == "auto" and speed["active"] is False and speed["threads"] == 2
    assert "CUDA only" in speed["reason"] and "compile_s" not in speed
    assert wm3c_main([*args[:-3], "--compile", "on", "--out", str(tmp_path / "on"), "--no-progress"]) == 2
    assert "--compile on, but torch.compile cannot run here" in capsys.readouterr().err
    assert not (tmp_path / "on").exists()  # nothing written
    with pytest.raises(SystemExit):
        wm3c_main([*args[:-3], "--threads", "0", "--out", str(tmp_path / "x")])
    assert "argument --threads: must be an int >= 1 or 'all', got '0'" in capsys.readouterr().err
