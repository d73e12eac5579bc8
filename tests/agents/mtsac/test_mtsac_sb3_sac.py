"""MT-SAC with one task and no task input is Stable-Baselines3's own SAC, update for update.

Both start from the same weights; each ``train`` step gets the same batch, and the policy's
Gaussian noise is a fixed pattern (so that the order in which the two implementations draw it
does not matter). After every update the actor, the critics, the target critics and the
temperature must be SB3's, and so must the losses.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from project_paths import load_script
from stable_baselines3 import SAC
from stable_baselines3.common.logger import configure
from stable_baselines3.common.type_aliases import ReplayBufferSamples

import compenv
from agents.common import load_config
from agents.mtsac.config import PRESETS_FILE, MTSACConfig
from agents.mtsac.envs import make_train_env
from agents.mtsac.model import build_model
from agents.mtsac.replay import TaskReplaySamples

TASK = "button-press"
N = 16


@pytest.fixture(scope="module")
def envs():
    overrides = ["train_tasks=[button-press]", "encoder.token_dim=0", "hidden=[32,32]", "gamma=0.9", "tau=0.2"]
    cfg = load_config(MTSACConfig, PRESETS_FILE, "state", overrides)
    vec = make_train_env([TASK], cfg.size, cfg.action_repeat, obs_mode="state")
    box = compenv.make(TASK, obs_mode="state", action_repeat=cfg.action_repeat)
    yield cfg, vec, box
    vec.close()
    box.close()


@pytest.fixture
def fixed_noise(monkeypatch):
    """Every Gaussian sample is ``loc + scale * pattern``: the same noise whichever model draws it first."""

    def rsample(self, sample_shape=th.Size()):  # noqa: B008 (torch's own default)
        pattern = 0.8 * th.sin(th.arange(self.loc.numel(), dtype=self.loc.dtype)).reshape(self.loc.shape)
        return self.loc + self.scale * pattern

    monkeypatch.setattr(th.distributions.Normal, "rsample", rsample)


def _models(cfg, vec, box):
    th.manual_seed(0)
    mt = build_model(cfg, vec, n_temperatures=1, learning_starts=10**6)
    sac = SAC(
        "MlpPolicy",
        box,
        learning_rate=cfg.lr,
        batch_size=N,
        tau=cfg.tau,
        gamma=cfg.gamma,
        ent_coef=f"auto_{cfg.init_temperature}",
        policy_kwargs={"net_arch": list(cfg.hidden)},
        device="cpu",
        seed=1,
    )
    assert cfg.alpha_lr == cfg.lr  # SB3's temperature learns at the policy's learning rate
    sac.policy.load_state_dict(mt.policy.state_dict())  # the same parameter names: no extractor weights
    for model in (mt, sac):
        model.set_logger(configure(None, []))
    return mt, sac


def _batches(tokens, count, seed=0):
    g = th.Generator().manual_seed(seed)
    for _ in range(count):
        state, next_state = th.randn(N, 39, generator=g), th.randn(N, 39, generator=g)
        actions = th.rand(N, 4, generator=g) * 2 - 1
        rewards = th.rand(N, 1, generator=g) * 10
        dones = (th.rand(N, 1, generator=g) < 0.25).float()
        tok = th.as_tensor(tokens, dtype=th.int64).expand(N, -1)
        ours = TaskReplaySamples(
            observations={"state": state, "tokens": tok},
            actions=actions,
            next_observations={"state": next_state, "tokens": tok},
            dones=dones,
            rewards=rewards,
            task_indices=th.zeros(N, dtype=th.int64),
        )
        yield ours, ReplayBufferSamples(state, actions, next_state, dones, rewards)


def _feed(model, data):
    model.replay_buffer.sample = lambda batch_size, env=None: data


def test_one_task_without_task_input_updates_as_sb3_sac(envs, fixed_noise):
    cfg, vec, box = envs
    mt, sac = _models(cfg, vec, box)
    tokens = compenv.get_task(TASK).token_ids
    for step, (ours, theirs) in enumerate(_batches(tokens, 3)):
        _feed(mt, ours)
        _feed(sac, theirs)
        mt.train(gradient_steps=1, batch_size=N)
        sac.train(gradient_steps=1, batch_size=N)
        got, want = mt.policy.state_dict(), sac.policy.state_dict()
        assert got.keys() == want.keys()
        for name in got:
            th.testing.assert_close(got[name], want[name], rtol=1e-5, atol=1e-6, msg=f"{name} after update {step}")
        th.testing.assert_close(mt.log_ent_coef.detach(), sac.log_ent_coef.detach().reshape(1), rtol=1e-5, atol=1e-7)
    assert mt.target_entropy == sac.target_entropy == -4.0
    logged = sac.logger.name_to_value
    assert mt.last_losses["train/critic"] == pytest.approx(logged["train/critic_loss"], rel=1e-4)
    assert mt.last_losses["train/actor"] == pytest.approx(logged["train/actor_loss"], rel=1e-4, abs=1e-5)


def test_one_task_replay_holds_sb3s_transitions_and_bootstraps_on_timeouts(envs):
    """The same seeded rollout (random actions, across an episode's end at the time limit) through
    SB3's ``learn``: MT-SAC's replay returns SB3's ``ReplayBuffer`` transitions, and the
    truncated step's TD target bootstraps (done 0), as SB3's ``handle_timeout_termination`` does."""
    cfg, vec, box = envs
    mt, sac = _models(cfg, vec, box)
    steps = 260  # episodes of 250 agent steps: one time-limit end inside the rollout
    for model in (mt, sac):
        model.learning_starts = 10**6  # uniform random actions, no update
        model.set_random_seed(7)
        model.learn(steps)
    ours = mt.replay_buffer._get_samples(np.arange(steps), np.zeros(steps, dtype=np.int64))
    theirs = sac.replay_buffer._get_samples(np.arange(steps))
    th.testing.assert_close(ours.observations["state"], theirs.observations.float(), rtol=1e-6, atol=1e-6)
    th.testing.assert_close(ours.next_observations["state"], theirs.next_observations.float(), rtol=1e-6, atol=1e-6)
    th.testing.assert_close(ours.actions, theirs.actions)
    th.testing.assert_close(ours.rewards, theirs.rewards, rtol=1e-6, atol=1e-5)
    th.testing.assert_close(ours.dones, theirs.dones)
    assert sac.replay_buffer.timeouts[249, 0] == 1 and mt.replay_buffer.timeouts[249, 0] == 1
    assert ours.dones.sum() == 0  # the suite's episodes end by truncation only
    # the last step's next observation is the final one, not the next episode's first
    assert not th.allclose(ours.next_observations["state"][249], ours.observations["state"][250])


def test_the_task_input_is_what_sets_one_task_mtsac_apart(envs, fixed_noise):
    """With the token embedding (the presets' ``token_dim``) the first update already departs."""
    cfg, vec, box = envs
    mt, _ = _models(cfg, vec, box)
    assert mt.policy.actor.features_extractor.token_embedding is None
    with_tokens = load_config(
        MTSACConfig, PRESETS_FILE, "state", ["train_tasks=[button-press]", "hidden=[32,32]", "encoder.token_dim=4"]
    )
    model = build_model(with_tokens, vec, n_temperatures=1, learning_starts=10**6)
    assert model.policy.actor.latent_pi[0].in_features == 39 + 4
    assert mt.policy.actor.latent_pi[0].in_features == 39


def test_token_dim_zero_gives_extractors_without_task_input():
    from gymnasium import spaces

    from agents.mtsac.networks import PixelTokenExtractor, StateTokenExtractor

    tokens = spaces.MultiDiscrete([3, 4])
    state = StateTokenExtractor(spaces.Dict({"state": spaces.Box(-1, 1, (39,)), "tokens": tokens}), token_dim=0)
    pixels = PixelTokenExtractor(
        spaces.Dict({"pixels": spaces.Box(0, 255, (3, 16, 16), dtype=np.uint8), "tokens": tokens}),
        channels=4,
        layers=1,
        features_dim=5,
        token_dim=0,
    )
    assert (state.features_dim, pixels.features_dim) == (39, 5)
    one_hot = th.zeros(2, 7)
    assert state({"state": th.ones(2, 39), "tokens": one_hot}).shape == (2, 39)
    assert pixels({"pixels": th.rand(2, 3, 16, 16), "tokens": one_hot}).shape == (2, 5)
    with pytest.raises(ValueError, match="token_dim must be >= 0"):
        StateTokenExtractor(spaces.Dict({"state": spaces.Box(-1, 1, (39,)), "tokens": tokens}), token_dim=-1)


def _comparison_script():
    return load_script("benchmarks/mtsac_vs_sac.py")


def test_comparison_script_refuses_bad_input_and_keeps_its_rows(tmp_path, capsys):
    script = _comparison_script()
    assert script.main(["--out", str(tmp_path / "a"), "--tasks", "door-open"]) == 2  # a test task
    assert "not wm3c train tasks" in capsys.readouterr().err
    assert script.main(["--out", str(tmp_path / "a"), "--steps", "1000", "--eval-every", "300"]) == 2
    assert "multiple of --eval-every" in capsys.readouterr().err
    assert script.main(["--out", str(tmp_path / "a"), "--mtsac-set", "learning_starts"]) == 2
    assert "KEY=VALUE" in capsys.readouterr().err
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "mine.txt").write_text("not the script's")
    assert script.main(["--out", str(tmp_path / "b")]) == 2  # never writes into a folder it did not make
    assert "give --resume" in capsys.readouterr().err
    assert script.label("mtsac", {"learning_starts": 100, "encoder.token_dim": 0}) == (
        "mtsac[encoder.token_dim=0,learning_starts=100]"
    )
    rows = [
        {"agent": a, "task": "button-press", "seed": s, "step": k, "success": k / 4000, "return": 1.5, "episodes": 10,
         "wall_s": 3.0, "commit": "abc"}
        for a in ("mtsac", "sac") for s in (1, 2) for k in (2000, 4000)
    ]  # fmt: skip
    script.write_rows(tmp_path / "results.csv", rows)
    assert script.read_rows(tmp_path / "results.csv") == rows
    assert script.main(["--plot", str(tmp_path / "results.csv")]) == 0
    assert (tmp_path / "curves.png").stat().st_size > 1000
    # the summary, computed by hand: seed 3 only for sac, reaching 0.8 at its second evaluation
    more = [{**rows[0], "agent": "sac", "seed": 3, "step": k, "success": v} for k, v in ((2000, 0.2), (4000, 0.9))]
    script.write_rows(tmp_path / "more.csv", more)
    capsys.readouterr()
    assert script.main(["--summary", str(tmp_path / "results.csv"), str(tmp_path / "more.csv")]) == 0
    table = capsys.readouterr().out.splitlines()
    assert table[0] == "| agent | task | seed 1 | seed 2 | seed 3 | mean |"
    assert table[2] == "| mtsac | button-press | 0.75 / 1.0 / 4k | 0.75 / 1.0 / 4k |  | 0.75 |"
    assert table[3] == "| sac | button-press | 0.75 / 1.0 / 4k | 0.75 / 1.0 / 4k | 0.55 / 0.9 / 4k | 0.68 |"
    assert script.main(["--summary", str(tmp_path / "results.csv"), "--reach", "0.5"]) == 0
    assert "0.75 / 1.0 / 2k" in capsys.readouterr().out  # 2000 / 4000 = 0.5 reaches 0.5
    assert script.main(["--summary", str(tmp_path / "nope.csv")]) == 2
    assert "no such file" in capsys.readouterr().err
