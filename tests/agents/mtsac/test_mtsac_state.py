"""MT-SAC in the state-observation mode (``obs_mode: state``) on real Meta-World: Meta-World's
39-float state vector beside the task's token embedding, nothing rendered."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch as th
from gymnasium import spaces

import compenv
from agents.common import ConfigError, RunDirError, load_config
from agents.mtsac import cli
from agents.mtsac.agent import MTSACAgent, load_agent
from agents.mtsac.config import PRESETS_FILE, MTSACConfig
from agents.mtsac.model import read_checkpoint
from agents.mtsac.networks import StateTokenExtractor
from agents.mtsac.replay import FrameReplayBuffer
from compenv import cli as compenv_cli

STEPS, LEARNING_STARTS = 200, 60
SMALL = [
    f"learning_starts={LEARNING_STARTS}",
    "batch_size=32",
    "hidden=[32,32]",
    "log_every=50",
    "checkpoint_every=100",
    "eval_every=100",
    "eval_episodes=1",
    "final_eval_episodes=1",
    "test_tasks=[door-open]",
]


@pytest.fixture(scope="module")
def state_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("mtsac-state") / "run"
    args = ["train", "--split", "wm3c", "--preset", "state", "--steps", str(STEPS), "--out", str(out)]
    assert cli.main(args + [a for s in SMALL for a in ("--set", s)]) == 0
    return out


def test_state_preset_and_config_checks():
    cfg = load_config(MTSACConfig, PRESETS_FILE, "state")
    assert cfg.obs_mode == "state" and cfg.train_tasks == ["button-press", "door-close"]
    assert (cfg.batch_size, cfg.learning_starts, cfg.gradient_steps, cfg.torch_threads) == (256, 2000, -1, 1)
    assert cfg.hidden == [256, 256] and cfg.steps == 40_000 and (cfg.eval_every, cfg.eval_episodes) == (4000, 5)
    with pytest.raises(ConfigError, match="obs_mode: 'rgb' is not allowed; allowed: 'pixels', 'state'"):
        load_config(MTSACConfig, PRESETS_FILE, "state", ["obs_mode=rgb"])
    with pytest.raises(ValueError, match="gradient_steps must be >= 1, or -1"):
        load_config(MTSACConfig, PRESETS_FILE, "state", ["gradient_steps=0"])
    # a state run has no image: an augmentation pad larger than the (unused) size is no error
    assert load_config(MTSACConfig, PRESETS_FILE, "state", ["size=4", "aug_pad=4"]).size == 4


def test_describe_names_the_mode_and_only_its_keys():
    def describe(preset: str, *overrides: str) -> str:
        return MTSACAgent(None, load_config(MTSACConfig, PRESETS_FILE, preset, list(overrides))).describe()

    state, pixels = describe("state"), describe("state", "obs_mode=pixels", "aug_pad=2")
    assert "obs_mode=state" in state and "obs_mode=pixels" in pixels
    assert "encoder.state_layers=[]" in state and "encoder.state_layers" not in pixels
    for key in (", size=", "aug_pad=", "encoder.channels=", "encoder.layers=", "encoder.features_dim="):
        assert key not in state and key in pixels, key
    # the keys of the other mode do not change the policy: no new stamp
    assert describe("state", "size=32", "encoder.channels=4") == state
    assert describe("state", "encoder.state_layers=[64]") != state


def test_state_extractor_reads_state_and_tokens():
    space = spaces.Dict(
        {"state": spaces.Box(-10, 10, (39,), dtype=np.float32), "tokens": spaces.MultiDiscrete([20, 22])}
    )
    plain = StateTokenExtractor(space, state_layers=[], token_dim=8)
    mlp = StateTokenExtractor(space, state_layers=[16, 12], token_dim=8)
    assert plain.features_dim == 39 + 8 and mlp.features_dim == 12 + 8
    state = th.randn(3, 39)
    tokens = th.zeros(3, 42)
    tokens[:, 1], tokens[:, 20 + 5] = 1, 1
    out = plain({"state": state, "tokens": tokens})
    assert th.equal(out[:, :39], state)  # without layers the state passes as it is
    other = tokens.clone()
    other[:, 25], other[:, 26] = 0, 1
    assert not th.allclose(mlp({"state": state, "tokens": tokens}), mlp({"state": state, "tokens": other}))
    with pytest.raises(ValueError, match="'state' and 'tokens'"):
        StateTokenExtractor(spaces.Dict({"pixels": spaces.Box(0, 255, (3, 8, 8), np.uint8)}))


def test_state_replay_stores_each_state_once_and_rebuilds_next():
    space = spaces.Dict(
        {"state": spaces.Box(-10, 10, (39,), dtype=np.float32), "tokens": spaces.MultiDiscrete([20, 22])}
    )
    act = spaces.Box(-1, 1, (4,), dtype=np.float32)
    buffer = FrameReplayBuffer(40, space, act, device="cpu", n_envs=2, min_episode_length=5)
    assert buffer.observations.dtype == np.float32 and buffer.observations.shape == (20, 2, 39)

    def obs(t: int) -> dict[str, np.ndarray]:
        return {"state": np.stack([np.full(39, t + 0.5 * e, np.float32) for e in range(2)]), "tokens": np.ones((2, 2))}

    for t in range(12):
        done = np.array([t % 5 == 4] * 2)
        nxt = obs(t + 1)
        if done.any():
            nxt = {"state": nxt["state"] + 1000, "tokens": nxt["tokens"]}  # the final state before the reset
        buffer.add(obs(t), nxt, np.zeros((2, 4)), np.zeros(2), done, [{"TimeLimit.truncated": True}] * 2)
    batch = buffer.sample(64)
    now = batch.observations["state"][:, 0].numpy()
    nxt = batch.next_observations["state"][:, 0].numpy()
    env = batch.task_indices.numpy()
    step = now - 0.5 * env
    ended = step % 5 == 4
    np.testing.assert_allclose(nxt[~ended], now[~ended] + 1)
    np.testing.assert_allclose(nxt[ended], now[ended] + 1001)


def test_state_run_writes_its_checkpoint_and_evaluation(state_run):
    for name in ("run.json", "config.yaml", "checkpoint.pt", "replay.npz", "metrics.jsonl"):
        assert (state_run / name).exists(), name
    payload, cfg, _ = read_checkpoint(state_run)
    assert cfg.obs_mode == "state" and payload["step"] == STEPS
    assert set(payload["extra"]["observation_space"]["spaces"]) == {"state", "tokens"}  # plain data, not a space
    # one gradient step per env step after learning_starts (two tasks: two per vector step)
    assert payload["extra"]["n_updates"] == STEPS - LEARNING_STARTS
    with np.load(state_run / "replay.npz") as data:
        assert data["observations"].shape == (50_000, 2, 39) and data["observations"].dtype == np.float32
        assert np.abs(data["observations"][: STEPS // 2]).sum() > 0
    rows = [json.loads(line) for line in (state_run / "metrics.jsonl").read_text().splitlines()]
    trained = [r for r in rows if r.get("train/critic") is not None]
    assert trained and all(np.isfinite(r["train/critic"]) for r in trained)
    assert [r["step"] for r in rows if "eval/train_success" in r] == [100, 200]
    periodic = compenv.Report.from_json(state_run / "evals" / "step000000100-train.json")
    assert periodic.tasks == ["button-press", "door-close"]
    for phase, tasks in (("train", ["button-press", "door-close"]), ("test", ["door-open"])):
        report = compenv.Report.from_json(state_run / "eval" / f"{phase}.json")
        assert report.tasks == tasks
        assert report.stamp["env_kwargs"]["obs_mode"] == "state"
        assert "obs_mode=state" in report.stamp["agent"] and ", size=" not in report.stamp["agent"]


def test_compenv_eval_loads_a_state_run(state_run, capsys, tmp_path):
    out = tmp_path / "report.json"
    argv = ["eval", "--agent", f"mtsac:{state_run}", "--split", "wm3c", "--phase", "test", "--episodes", "1"]
    assert compenv_cli.main([*argv, "--env", "obs_mode=state", "--out", str(out)]) == 0
    report = compenv.Report.from_json(out)
    assert "door-open" in report.tasks and report.stamp["env_kwargs"]["obs_mode"] == "state"
    assert report.stamp["agent"].startswith("mtsac(") and "obs_mode=state" in report.stamp["agent"]
    assert "door-open" in capsys.readouterr().out


def test_mode_mismatch_names_both_modes(state_run, tmp_path):
    agent = load_agent(state_run)
    state = np.zeros(39)
    assert agent.act(state, {"token_ids": np.array([1, 2])}).shape == (4,)
    both = r"obs_mode='state', the env gives obs_mode='pixels'"
    with pytest.raises(ValueError, match=both):
        agent.act(np.zeros((64, 64, 3), dtype=np.uint8), {"token_ids": np.array([1, 2])})
    with pytest.raises(ValueError, match=both):
        agent.act({"pixels": np.zeros((64, 64, 3), dtype=np.uint8), "tokens": np.array([1, 2])}, {})
    batch = agent.clone()
    batch.start_batch(["button-press", "door-close"])
    assert batch.act_batch(np.zeros((2, 39)), [{}, {}]).shape == (2, 4)
    with pytest.raises(ValueError, match="act_batch: this MT-SAC checkpoint was trained with " + both):
        batch.act_batch(np.zeros((2, 32, 32, 3), dtype=np.uint8), [{}, {}])
    # the protocol's evaluation on pixels (its default) of a state checkpoint
    with pytest.raises(ValueError, match=both):
        compenv.evaluate(agent, "wm3c", phase="test", tasks=["door-open"], episodes=1, size=32)
    # adaptation on an env of the other mode
    env = compenv.make("door-open", size=32)
    try:
        with pytest.raises(ValueError, match=r"adapt: .*obs_mode 'state', the env gives obs_mode 'pixels'"):
            agent.clone().adapt("door-open", env, 10)
    finally:
        env.close()
    # a pixel checkpoint on a state env
    pixel_cfg = load_config(MTSACConfig, PRESETS_FILE, "tiny")
    with pytest.raises(ValueError, match=r"obs_mode='pixels', the env gives obs_mode='state'.*obs_mode=pixels"):
        MTSACAgent(None, pixel_cfg).act(state, {"token_ids": np.array([1, 2])})
    # resuming a state run as a pixel run
    from agents.mtsac.train import train

    cfg = load_config(MTSACConfig, PRESETS_FILE, "state", [*SMALL, "steps=300", "obs_mode=pixels"])
    with pytest.raises(RunDirError, match="obs_mode"):
        train(cfg, state_run, resume=True)


def test_state_agent_adapts_on_a_state_env(state_run):
    agent = load_agent(state_run).clone()
    env = compenv.make("door-open", obs_mode="state")
    try:
        agent.adapt("door-open", env, 8)
    finally:
        env.close()
    assert agent.adapted_steps == 8 and agent._adapt_model.replay_buffer.observations.shape[-1] == 39
