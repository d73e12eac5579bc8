"""MT-SAC end to end on real pixel Meta-World (tiny preset: 2 tasks, 32x32, a few hundred steps)."""

from __future__ import annotations

import json
import shutil
import tempfile

import numpy as np
import pytest
import torch as th

import compenv
from agents.common import CheckpointError, ConfigError, RunDir, RunDirError, load_config, save_checkpoint
from agents.mtsac import cli
from agents.mtsac.agent import MTSACAgent, load_agent
from agents.mtsac.config import PRESETS, PRESETS_FILE, MTSACConfig
from agents.mtsac.envs import make_train_env
from agents.mtsac.model import build_model, read_checkpoint, restore

TINY = ["learning_starts=60", "log_every=40", "checkpoint_every=100", "eval_every=150", "seed=4"]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("mtsac") / "tiny"
    args = ["train", "--split", "wm3c", "--preset", "tiny", "--steps", "160", "--out", str(out)]
    assert cli.main(args + [a for s in TINY for a in ("--set", s)]) == 0
    return out


def test_wm3c_plot_reads_an_mtsac_run_from_its_evaluation_reports(run_dir, tmp_path):
    from agents.wm3c.curves import load_curves, plot_runs

    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    evals = {r["step"]: r["eval/train_success"] for r in rows if "eval/train_success" in r}
    curves = load_curves([str(run_dir)], "success")
    assert list(curves) == ["mtsac"] and evals
    assert curves["mtsac"]["train"] == {s: [pytest.approx(v)] for s, v in evals.items()}
    written = plot_runs([f"sac={run_dir}"], tmp_path / "c.png")  # auto: success on Meta-World
    assert [p.name for p in written] == ["c.png", "c-tasks.png"]


def test_presets_load_and_reject_unknown_keys():
    for preset in PRESETS:
        cfg = load_config(MTSACConfig, PRESETS_FILE, preset)
        assert cfg.split == "wm3c"
    assert load_config(MTSACConfig, PRESETS_FILE, "paper").steps == 5_000_000
    with pytest.raises(ConfigError, match="encoder.depth"):
        load_config(MTSACConfig, PRESETS_FILE, "tiny", ["encoder.depth=3"])
    with pytest.raises(ConfigError, match="size"):
        load_config(MTSACConfig, PRESETS_FILE, "tiny", ["size=2"])


def test_describe_names_every_key_that_shapes_the_policy():
    """Report.merge compares describe(): ablations must differ, seeds of one config must not."""

    def describe(*overrides: str) -> str:
        return MTSACAgent(None, load_config(MTSACConfig, PRESETS_FILE, "tiny", list(overrides))).describe()

    base = describe()
    for key in ("per_task_temperature=false", "aug_pad=0", "lr=1e-3", "tau=0.05", "init_temperature=1.0"):
        assert describe(key) != base, key
    for key in ("action_repeat=1", "encoder.token_dim=4", "adapt_buffer_size=500", "gamma=0.9", "alpha_lr=1e-3"):
        assert describe(key) != base, key
    assert describe("seed=3", "log_every=7", "torch_threads=2", "checkpoint_every=9") == base
    from agents.common import config_to_dict
    from agents.mtsac.agent import NOT_DESCRIBED

    cfg = load_config(MTSACConfig, PRESETS_FILE, "tiny")
    keys = [k for k, v in config_to_dict(cfg).items() if not isinstance(v, dict)] + ["encoder.channels"]
    missing = [k for k in keys if k not in NOT_DESCRIBED and f"{k}=" not in base]
    assert not missing, f"describe() leaves out {missing}"


def test_tiny_run_writes_its_report(run_dir):
    for name in ("run.json", "config.yaml", "checkpoint.pt", "replay.npz", "metrics.jsonl", "metrics.csv"):
        assert (run_dir / name).exists(), name
    assert any((run_dir / "tb").iterdir())
    assert (run_dir / "plots" / "losses.png").stat().st_size > 1000
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    trained = [r for r in rows if r.get("train/critic") is not None]
    assert trained and all(np.isfinite(r["train/critic"]) for r in trained)
    assert {"temperature/button-press", "temperature/door-close"} <= set(trained[-1])
    # the periodic evaluation (compenv.evaluate on the train tasks) ran once, at step 150
    evaluated = [r for r in rows if "eval/train_success" in r]
    assert [r["step"] for r in evaluated] == [150]
    assert {"eval_success/button-press", "eval_success/door-close"} <= set(evaluated[0])
    assert (run_dir / "plots" / "rollout.png").exists()
    train_report = compenv.Report.from_json(run_dir / "eval" / "train.json")
    assert train_report.tasks == ["button-press", "door-close"]
    # the protocol's evaluation seed 0 for every training seed (paired episodes), the run named by its seed
    assert train_report.seeds == [0] and train_report.runs == ["seed4"]
    test_report = compenv.Report.from_json(run_dir / "eval" / "test.json")
    assert test_report.tasks == ["door-open"] and test_report.stamp["agent"].startswith("mtsac(")
    assert "door-open" in (run_dir / "eval" / "test.md").read_text()
    payload, cfg, _ = read_checkpoint(run_dir)
    assert payload["step"] == 160 and cfg.size == 32
    # one temperature per task, and they moved away from their common start
    assert payload["extra"]["log_ent_coef"].shape == (2,)
    assert not th.allclose(payload["extra"]["log_ent_coef"], th.log(th.tensor(cfg.init_temperature)))


def test_save_load_round_trips_the_policy(run_dir, tmp_path):
    payload, cfg, run = read_checkpoint(run_dir)
    env = make_train_env(cfg.train_tasks, cfg.size, cfg.action_repeat)
    try:
        model = build_model(cfg, env, n_temperatures=2)
        fresh = {k: v.clone() for k, v in model.policy.state_dict().items()}
        restore(model, payload, run)
        assert model.replay_buffer.size() == 80  # 160 steps over 2 tasks, restored with the checkpoint
        # learn will reset the env: the newest saved transition ends its episode as a truncation
        replay = model.replay_buffer
        assert replay.dones[79].all() and replay.timeouts[79].all() and (replay.final_index[79] >= 0).all()
        assert not replay.dones[78].any()
        # a replay newer than the checkpoint (a crash between the two writes) is not used
        stale_run = tmp_path / "stale"
        shutil.copytree(run_dir, stale_run)
        with np.load(stale_run / "replay.npz") as data:
            state = {k: data[k] for k in data.files}
        np.savez(stale_run / "replay.npz", **{**state, "checkpoint_step": np.asarray(payload["step"] + 2)})
        stale = build_model(cfg, env, n_temperatures=2)
        with pytest.warns(UserWarning, match="empty replay"):
            restore(stale, payload, RunDir.open(stale_run))
        assert stale.replay_buffer.size() == 0
        # without its replay, a resumed run acts with its policy but updates only once the replay holds
        # learning_starts (60) transitions: 40 vector steps of 2 tasks, updates from the 30th on
        n_updates = stale._n_updates
        stale.learn(total_timesteps=80, reset_num_timesteps=False, log_interval=None)
        assert stale.replay_buffer.size() == 40 and stale._n_updates == n_updates + 11
    finally:
        env.close()
    restored = model.policy.state_dict()
    assert any(not th.equal(fresh[k], restored[k]) for k in fresh), "checkpoint equals a fresh init"
    agent = load_agent(str(run_dir))
    rng = np.random.default_rng(0)
    for _ in range(3):
        obs = rng.integers(0, 256, (32, 32, 3), dtype=np.uint8)
        info = {"token_ids": np.array([3, 5])}
        expected, _ = model.policy.predict(
            {"pixels": obs.transpose(2, 0, 1)[None], "tokens": np.array([[3, 5]])}, deterministic=True
        )
        np.testing.assert_allclose(agent.act(obs, info), expected[0], atol=1e-6)


def test_learning_leaves_no_logger_folder_in_the_temp_dir(tmp_path, monkeypatch):
    """SB3 makes an empty ``SB3-<time>`` folder in the system's temp dir at every ``learn()`` unless the
    model carries a logger of its own; training and adaptation must not litter it."""
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    monkeypatch.delenv("SB3_LOGDIR", raising=False)  # SB3's default folder, not the suite's (conftest)
    cfg = load_config(MTSACConfig, PRESETS_FILE, "tiny", TINY)
    env = make_train_env(cfg.train_tasks, cfg.size, cfg.action_repeat)
    try:
        model = build_model(cfg, env, n_temperatures=2)
        model.learn(total_timesteps=4, log_interval=None)
        model.learn(total_timesteps=4, reset_num_timesteps=False, log_interval=None)  # as adapt does
    finally:
        env.close()
    assert model.num_timesteps == 8
    assert not list(tmp_path.glob("SB3-*"))


def test_tokens_reach_the_policy(run_dir):
    agent = load_agent(run_dir)
    obs = compenv.make("button-press", size=32).reset(seed=0)[0]
    actions = {}
    for task in ("button-press", "door-close", "door-open", "faucet-close"):
        agent.reset(compenv.get_task(task))
        actions[task] = agent.act(obs, {})
    names = list(actions)
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            assert not np.allclose(actions[a], actions[b], atol=1e-4), f"{a} and {b} act the same"
    # the tokens of the observation (include_tokens=True) win over the last reset
    dict_obs = {"pixels": obs, "tokens": np.asarray(compenv.get_task("door-open").token_ids)}
    np.testing.assert_allclose(agent.act(dict_obs, {}), actions["door-open"], atol=1e-6)


@pytest.mark.slow
def test_resume_continues_and_refuses_another_config(run_dir, tmp_path):
    run_dir = shutil.copytree(run_dir, tmp_path / "resumed")  # the other tests keep the 160-step run
    args = ["train", "--preset", "tiny", "--steps", "200", "--out", str(run_dir), "--resume"]
    assert cli.main(args + [a for s in TINY for a in ("--set", s)]) == 0
    payload, _, _ = read_checkpoint(run_dir)
    assert payload["step"] == 200
    steps = [json.loads(line)["step"] for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    assert steps == sorted(steps) and steps[-1] == 200
    from agents.mtsac.train import train

    cfg = load_config(MTSACConfig, PRESETS_FILE, "tiny", [*TINY, "steps=300", "batch_size=8"])
    with pytest.raises(RunDirError, match="batch_size"):
        train(cfg, run_dir, resume=True)
    with pytest.raises(RunDirError, match="already holds a run"):
        train(cfg, run_dir)


@pytest.mark.slow
def test_a_run_stopped_before_its_final_evaluation_resumes_into_that_evaluation_only(run_dir, tmp_path):
    run_dir = shutil.copytree(run_dir, tmp_path / "stopped")
    before = json.loads((run_dir / "eval" / "test.json").read_text())
    checkpoint = (run_dir / "checkpoint.pt").read_bytes()
    (run_dir / "eval" / "test.json").unlink()  # as if killed during the final evaluation
    args = ["train", "--split", "wm3c", "--preset", "tiny", "--steps", "160", "--out", str(run_dir), "--resume"]
    args += [a for s in TINY for a in ("--set", s)]
    assert cli.main(args) == 0
    after = json.loads((run_dir / "eval" / "test.json").read_text())
    assert after["episodes"] == before["episodes"]  # the same policy on the same episodes: the same results
    assert (run_dir / "checkpoint.pt").read_bytes() == checkpoint  # no training step was taken
    # with its final evaluation in place, the run is finished: resuming it again says so
    from agents.mtsac.train import train

    cfg = load_config(MTSACConfig, PRESETS_FILE, "tiny", [*TINY, "steps=160", "split=wm3c"])
    with pytest.raises(ValueError, match=r"already at step 160 >= --steps 160 and has its final evaluation"):
        train(cfg, run_dir, resume=True)


def _state(policy) -> dict[str, th.Tensor]:
    return {k: v.clone() for k, v in policy.state_dict().items()}


def _same(a: dict[str, th.Tensor], b: dict[str, th.Tensor]) -> bool:
    return all(th.equal(a[k], b[k]) for k in a)


@pytest.mark.slow
def test_adapt_fine_tunes_every_parameter(run_dir):
    base = load_agent(run_dir)
    before = _state(base.policy)
    learner = base.clone()
    env = compenv.make("door-open", size=32)
    try:
        learner.adapt(compenv.get_task("door-open"), env, 60)
        snapshot = learner.clone()  # what evaluate_adaptation evaluates at budget 60
        at_60 = _state(snapshot.policy)
        learner.adapt(compenv.get_task("door-open"), env, 30)  # continues the same fine-tuning
    finally:
        env.close()
    # the clone taken at 60 steps did not move with the learner
    assert _same(_state(snapshot.policy), at_60) and not _same(_state(learner.policy), at_60)
    assert snapshot.adapted_steps == 60
    assert learner.adapted_steps == 90 and learner._adapt_model.num_timesteps == 90
    # the env was reset between the two calls: step 60 ended the first episode (a truncation)
    replay = learner._adapt_model.replay_buffer
    assert replay.dones[59, 0] == 1 and replay.timeouts[59, 0] == 1 and replay.final_index[59, 0] >= 0
    assert replay.dones[:59, 0].sum() == 0 and replay.dones[60:90, 0].sum() == 0
    after = learner.policy.state_dict()
    changed = {k.split(".")[0] + "." + k.split(".")[1] for k in after if not th.equal(after[k], before[k])}
    assert {"actor.latent_pi", "critic.qf0", "critic.features_extractor"} <= changed
    assert all(th.equal(v, base.policy.state_dict()[k]) for k, v in before.items()), "adapt changed the base agent"
    # another task starts again from the checkpoint (5 steps < adapt_learning_starts: no update yet)
    other = compenv.make("door-close", size=32)
    try:
        learner.adapt(compenv.get_task("door-close"), other, 5)
    finally:
        other.close()
    assert learner.adapted_steps == 5 and _same(_state(learner.policy), before)


def test_adapt_follows_the_env_seed_not_the_config_seed(run_dir):
    """The env handed to adapt was reset with the protocol's seed: the fine-tuning keeps it (its frames
    and the random actions of adapt_learning_starts depend on it), and one seed gives one run."""
    base = load_agent(run_dir)
    runs = []
    for seed in (1, 1, 2):
        learner = base.clone()
        env = compenv.make("door-open", size=32)
        try:
            env.reset(seed=seed)
            learner.adapt("door-open", env, 4)
        finally:
            env.close()
        replay = learner._adapt_model.replay_buffer
        runs.append((replay.observations[:4, 0].copy(), replay.actions[:4, 0].copy()))
    (frames1, actions1), (frames1b, actions1b), (frames2, actions2) = runs
    assert np.array_equal(frames1, frames1b) and np.array_equal(actions1, actions1b)
    assert not np.array_equal(frames1[0], frames2[0]), "the env was reset with another seed than the protocol's"
    assert not np.allclose(actions1, actions2)


@pytest.mark.slow
def test_adapt_cli_runs_the_adaptation_protocol(run_dir, tmp_path):
    out = tmp_path / "adapt"
    args = ["adapt", "--checkpoint", str(run_dir), "--task", "door-open", "--steps", "40", "--episodes", "1"]
    assert cli.main([*args, "--out", str(out)]) == 0
    data = json.loads((out / "adaptation.json").read_text())
    assert data["adapted"] is True
    assert [row["budget"] for row in data["curves"]["door-open"]] == [0, 40]


def test_compenv_evaluates_a_run_through_the_plugin(run_dir):
    report = compenv.evaluate(f"mtsac:{run_dir}", "wm3c", phase="test", tasks=["door-open"], episodes=1, size=32)
    assert report.tasks == ["door-open"] and report.stamp["agent"].startswith("mtsac(")


def test_compenv_eval_refuses_a_checkpoint_that_would_run_code(run_dir, tmp_path, crafted_checkpoint, capsys):
    from compenv.cli import main

    hostile, marker = tmp_path / "run", tmp_path / "written-by-the-checkpoint"
    shutil.copytree(run_dir, hostile)
    crafted_checkpoint(hostile / "checkpoint.pt", marker, fmt=1)
    args = ["eval", "--agent", f"mtsac:{hostile}", "--split", "wm3c", "--phase", "test", "--episodes", "1"]
    with pytest.raises(SystemExit) as stop:
        main([*args, "--out", str(tmp_path / "report.json")])
    assert stop.value.code == 2
    assert "was not loaded: it needs objects that no compenv checkpoint holds (io.open)" in capsys.readouterr().err
    assert not marker.exists() and not (tmp_path / "report.json").exists()


def test_bad_input_gives_clear_errors(run_dir, tmp_path):
    with pytest.raises(RunDirError, match="not a run folder"):
        load_agent(tmp_path)
    with pytest.raises(CheckpointError, match="does not exist"):
        load_agent(tmp_path / "missing.pt")
    other = save_checkpoint(tmp_path / "wm3c.pt", agent="wm3c", config={"a": 1}, step=0)
    with pytest.raises(CheckpointError, match="agent 'wm3c', not of 'mtsac'"):
        load_agent(other)
    assert cli.main(["adapt", "--checkpoint", str(other), "--task", "door-open", "--steps", "10"]) == 2
    agent = load_agent(run_dir)
    with pytest.raises(ValueError, match="size=32"):
        agent.act(np.zeros((64, 64, 3), dtype=np.uint8), {"token_ids": np.array([1, 2])})
    with pytest.raises(ValueError, match="tokens"):
        agent.clone().act(np.zeros((32, 32, 3), dtype=np.uint8), {})
    cfg = load_config(MTSACConfig, PRESETS_FILE, "tiny", ["train_tasks=[door-open]"])
    from agents.mtsac.train import train

    with pytest.raises(ValueError, match="not train tasks of split 'wm3c'"):
        train(cfg, tmp_path / "bad")
    cfg = load_config(MTSACConfig, PRESETS_FILE, "tiny", ["split=synthetic", "train_tasks=null", "test_tasks=null"])
    with pytest.raises(ValueError, match="family 'synthetic', not 'metaworld'"):
        train(cfg, tmp_path / "bad")
    assert isinstance(agent, MTSACAgent)
