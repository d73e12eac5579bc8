"""agents.common: configs, run folders, metric logs, checkpoints and curves."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch

from agents.common import (
    CheckpointError,
    ConfigError,
    MetricLogger,
    RunDir,
    RunDirError,
    config_diff,
    config_from_dict,
    config_to_dict,
    load_checkpoint,
    load_config,
    plot_curves,
    save_checkpoint,
)


@dataclasses.dataclass(frozen=True)
class Inner:
    width: int = 8
    act: str = "silu"


@dataclasses.dataclass(frozen=True)
class Cfg:
    lr: float = 1e-3
    steps: int = 100
    factorized: bool = True
    sizes: tuple[int, ...] = (1, 2)
    name: str | None = None
    inner: Inner = dataclasses.field(default_factory=Inner)


PRESETS = """
small: {lr: 0.0003, inner: {width: 64}}
tiny: {base: small, steps: 3, inner: {act: relu}}
"""


@pytest.fixture
def presets(tmp_path):
    path = tmp_path / "presets.yaml"
    path.write_text(PRESETS)
    return path


def test_presets_inherit_and_overrides_apply(presets):
    cfg = load_config(Cfg, presets, "tiny", ["factorized=false", "inner.width=16", "sizes=[4, 5, 6]"])
    assert cfg == Cfg(lr=3e-4, steps=3, factorized=False, sizes=(4, 5, 6), inner=Inner(width=16, act="relu"))
    assert config_from_dict(Cfg, config_to_dict(cfg)) == cfg
    assert isinstance(load_config(Cfg, presets, "small", {"lr": 1}).lr, float)  # an int is a valid float


def test_bad_presets_keys_and_values_are_named(presets):
    with pytest.raises(ConfigError, match="unknown preset 'huge'; known: small, tiny"):
        load_config(Cfg, presets, "huge")
    with pytest.raises(ConfigError, match=r"unknown config keys: inner.depth; allowed: inner.width, inner.act"):
        load_config(Cfg, presets, "tiny", ["inner.depth=3"])
    with pytest.raises(ConfigError, match="unknown config keys: lrr"):
        load_config(Cfg, presets, "tiny", ["lrr=3"])
    with pytest.raises(ConfigError, match="steps: expected an int, got 'many'"):
        load_config(Cfg, presets, "tiny", ["steps=many"])
    with pytest.raises(ConfigError, match="factorized: expected true or false, got 1"):
        load_config(Cfg, presets, "tiny", ["factorized=1"])
    with pytest.raises(ConfigError, match="must look like key=value"):
        load_config(Cfg, presets, "tiny", ["steps"])


def test_config_diff_names_nested_keys():
    assert config_diff({"a": 1, "b": {"c": 2, "d": 3}}, {"a": 1, "b": {"c": 5}, "e": 0}) == ["b.c", "b.d", "e"]


def test_run_dir_create_resume_and_refusals(tmp_path):
    cfg = {"lr": 0.1, "model": {"width": 4}}
    run = RunDir.create(tmp_path / "r", agent="mtsac", config=cfg)
    assert run.config() == cfg and run.info()["agent"] == "mtsac"
    with pytest.raises(RunDirError, match="already holds a run; pass --resume"):
        RunDir.create(tmp_path / "r", agent="mtsac", config=cfg)
    with pytest.raises(
        RunDirError,
        match=r"mismatched keys: model.width \(model.width: the run's 4, now 8\)\. "
        r"Resume with the run's own values \(--set model.width=4\) or choose another --out",
    ):
        RunDir.create(tmp_path / "r", agent="mtsac", config={"lr": 0.1, "model": {"width": 8}}, resume=True)
    with pytest.raises(RunDirError, match="run of agent 'mtsac', not of 'wm3c'"):
        RunDir.open(tmp_path / "r", agent="wm3c")
    with pytest.raises(RunDirError, match="holds no run"):
        RunDir.create(tmp_path / "other", agent="mtsac", config=cfg, resume=True)
    assert RunDir.create(tmp_path / "r", agent="mtsac", config=cfg, resume=True).path == run.path


def test_a_resume_whose_run_predates_a_config_key_names_the_migration_not_a_set_option(tmp_path):
    run = RunDir.create(tmp_path / "r", agent="wm3c", config={"lr": 0.1, "model": {"width": 4}})
    newer = {"lr": 0.1, "model": {"width": 4, "depth": 2}, "mae": {"batch": 0}}
    with pytest.raises(RunDirError) as err:
        RunDir.create(run.path, agent="wm3c", config=newer, resume=True)
    message = str(err.value)
    assert "its config predates the keys mae, model.depth" in message
    assert f"run `wm3c migrate {run.path}`" in message
    assert "<missing>" not in message and "--set" not in message
    with pytest.raises(RunDirError, match=r"then resume; other keys differ too: lr \(lr: the run's 0.1, now 0.2\)$"):
        RunDir.create(run.path, agent="wm3c", config={**newer, "lr": 0.2}, resume=True)


def test_run_json_names_the_commit_of_the_code(tmp_path):
    """run.json records the git commit the code ran at (as git itself says), so every number of a run
    can be traced to its code; no commit outside a git checkout."""
    import subprocess
    from pathlib import Path

    import compenv

    root = Path(compenv.__file__).resolve().parent.parent
    info = RunDir.create(tmp_path / "r", agent="mtsac", config={"lr": 0.1}).info()
    if not (root / ".git").exists():
        assert info["code"] == {}
        return
    head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, check=True)
    assert info["code"]["commit"] == head.stdout.strip() and len(info["code"]["commit"]) == 40
    assert isinstance(info["code"]["dirty"], bool)


def test_metric_logger_writes_jsonl_csv_tensorboard_and_trims_on_resume(tmp_path):
    run = RunDir.create(tmp_path / "r", agent="a", config={})
    with MetricLogger(run) as log:
        for step in range(5):
            log.log(step, {"loss/rep": 1.0 / (step + 1), "loss/kl": float("nan") if step == 2 else step})
    rows = run.metrics()
    assert [r["step"] for r in rows] == [0, 1, 2, 3, 4] and rows[2]["loss/kl"] is None
    assert run.csv_path.read_text().splitlines()[0] == "step,loss/kl,loss/rep"
    assert any(run.tb_dir.iterdir())
    MetricLogger(run, tensorboard=False, resume_step=2).close()
    assert [r["step"] for r in run.metrics()] == [0, 1, 2]
    png = plot_curves(run.metrics(), run.plots_dir / "curves.png", smooth=2)
    assert png.read_bytes()[:4] == b"\x89PNG"
    plot_curves(run.metrics(), run.plots_dir / "some.png", keys=["loss/rep", "loss/never_logged"])  # absent: skipped
    with pytest.raises(ValueError, match="no metrics to plot"):
        plot_curves(run.metrics(), run.plots_dir / "none.png", keys=["loss/never_logged"])


def test_checkpoint_round_trip_and_refusals(tmp_path):
    torch.manual_seed(0)
    model = torch.nn.Linear(3, 2)
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    model(torch.ones(1, 3)).sum().backward()
    opt.step()
    path = save_checkpoint(
        tmp_path / "c.pt",
        agent="wm3c",
        config={"a": 1, "steps": 5},
        step=7,
        modules={"m": model},
        optimizers={"o": opt},
    )
    expected_next = torch.rand(3)  # what the generator gives after the save...
    payload = load_checkpoint(path, agent="wm3c", config={"a": 1, "steps": 9}, ignore_keys=("steps",))
    from agents.common import restore_rng_state

    restore_rng_state(payload["rng"])
    assert torch.equal(torch.rand(3), expected_next)  # ... is given again after restoring its state
    other = torch.nn.Linear(3, 2)
    other.load_state_dict(payload["modules"]["m"])
    assert all(torch.equal(a, b) for a, b in zip(model.state_dict().values(), other.state_dict().values(), strict=True))
    assert payload["step"] == 7 and payload["optimizers"]["o"]["state"]
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "missing.pt", agent="wm3c")
    with pytest.raises(CheckpointError, match="checkpoint of agent 'wm3c', not of 'mtsac'"):
        load_checkpoint(path, agent="mtsac")
    with pytest.raises(CheckpointError, match="mismatched keys: a, steps"):
        load_checkpoint(path, agent="wm3c", config={"a": 2, "steps": 9})
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        load_checkpoint(tmp_path / "junk.pt", agent="wm3c")
    assert not list(tmp_path.glob(".*"))  # the atomic save left no temporary file
    json.dumps(payload["config"])
    assert np.isfinite(payload["modules"]["m"]["weight"].numpy()).all()


def test_override_values_read_as_their_field_wants(presets):
    cfg = load_config(Cfg, presets, "tiny", ["lr=3e-4", "name=123", "steps=1_000"])
    assert cfg.lr == 3e-4 and cfg.name == "123" and cfg.steps == 1000  # YAML 1.1 reads 3e-4 as a string
    assert load_config(Cfg, presets, "tiny", ["name=on"]).name == "on"  # a str field gets the text
    assert load_config(Cfg, presets, "tiny", ["name=null"]).name is None
    with pytest.raises(ConfigError, match=r"name: \[1\] is not a str or NoneType"):
        load_config(Cfg, presets, "tiny", {"name": [1]})


@dataclasses.dataclass(frozen=True)
class WithPlainDefault:
    inner: Inner = Inner(width=16)


def test_a_partial_nested_override_keeps_a_plain_default():
    cfg = config_from_dict(WithPlainDefault, {"inner": {"act": "relu"}})
    assert cfg.inner == Inner(width=16, act="relu")


def test_require_at_least_names_the_key_and_its_bound():
    from agents.common import require_at_least

    require_at_least(Inner(width=1), 1, ("width",))
    with pytest.raises(ConfigError, match=r"model.width must be >= 1, got 0"):
        require_at_least(Inner(width=0), 1, ("width",), prefix="model.")


def test_a_checkpoint_that_would_run_code_is_refused_and_runs_nothing(tmp_path, crafted_checkpoint):
    import random

    from agents.common.migrate import MigrationError, plan_migration
    from agents.mtsac.migrate import MIGRATION

    marker = tmp_path / "written-by-the-checkpoint"
    for fmt, name in ((3, "evil.pt"), (1, "evil1.pt")):  # the migration reads format 1's NumPy arrays, never this
        path = crafted_checkpoint(tmp_path / name, marker, fmt)
        with pytest.raises(CheckpointError, match=r"was not loaded: it needs objects .*\(io\.open\).*could run code"):
            load_checkpoint(path, agent="mtsac")
        with pytest.raises(MigrationError, match=r"was not loaded: it needs objects .*\(io\.open\).*could run code"):
            plan_migration(path, MIGRATION)
        assert not marker.exists()
    torch.load(path, weights_only=False)  # the file is live: a plain unpickling writes the file
    assert marker.exists()
    # the checkpoints written now load with weights_only=True and nothing allowed beyond it
    random.seed(3)
    np.random.seed(3)
    saved = save_checkpoint(tmp_path / "c.pt", agent="wm3c", config={}, step=0)
    want = (random.random(), np.random.normal(size=3), np.random.random())
    payload = torch.load(saved, weights_only=True)
    assert isinstance(payload["rng"]["numpy"]["key"], torch.Tensor)
    from agents.common import restore_rng_state

    restore_rng_state(payload["rng"])
    assert random.random() == want[0]
    np.testing.assert_array_equal(np.random.normal(size=3), want[1])  # the Gaussian cache comes back too
    assert np.random.random() == want[2]


def test_a_format_1_checkpoint_is_refused_naming_the_migration_which_brings_its_state_and_spaces(tmp_path, capsys):
    """As the code before format 2 wrote it: NumPy's RNG tuple (an array), torch's version object and,
    for MT-SAC, pickled Gymnasium spaces (a seeded one holds a NumPy Generator)."""
    import random

    import gymnasium as gym

    from agents.common import restore_rng_state
    from agents.common.migrate import MigrationError, plan_migration, read_checkpoint
    from agents.mtsac.cli import main as mtsac
    from agents.mtsac.migrate import MIGRATION
    from agents.mtsac.spaces import space_from_data
    from agents.wm3c.migrate import MIGRATION as WM3C_MIGRATION

    box = gym.spaces.Box(-1.0, 1.0, (4,), np.float32)
    box.seed(0)
    tokens = gym.spaces.MultiDiscrete([20, 22])
    obs_space = gym.spaces.Dict({"pixels": gym.spaces.Box(0, 255, (3, 8, 8), np.uint8), "tokens": tokens})
    np.random.seed(5)
    payload = {"format": 1, "agent": "mtsac", "config": {"steps": 10}, "step": 3, "modules": {}, "optimizers": {},
               "rng": {"python": random.getstate(), "numpy": np.random.get_state(), "torch": torch.get_rng_state()},
               "extra": {"observation_space": obs_space, "action_space": box},
               "versions": {"torch": torch.__version__}}  # fmt: skip
    path = tmp_path / "old.pt"
    torch.save(payload, path)
    want = np.random.random(4)
    original = path.read_bytes()
    with pytest.raises(CheckpointError, match=r"as checkpoints of format 1 did: run `mtsac migrate .*old\.pt`"):
        load_checkpoint(path, agent="mtsac")
    assert mtsac(["migrate", "--dry-run", str(path)]) == 0
    assert "would rewrite" in capsys.readouterr().out and path.read_bytes() == original  # a dry run writes nothing
    assert mtsac(["migrate", str(path)]) == 0
    assert (tmp_path / "old.pt.bak").read_bytes() == original
    loaded = load_checkpoint(path, agent="mtsac")
    assert torch.load(path, weights_only=True)["format"] == loaded["format"] == 3  # plain data now
    assert space_from_data(loaded["extra"]["action_space"]) == box
    assert space_from_data(loaded["extra"]["observation_space"]) == obs_space
    assert loaded["config"]["steps"] == 10 and loaded["config"]["obs_mode"] == "pixels"  # every key, as it ran
    restore_rng_state(loaded["rng"])
    np.testing.assert_array_equal(np.random.random(4), want)
    assert plan_migration(path, MIGRATION) == []  # up to date: a second run changes nothing
    torch.save(payload, path)
    assert mtsac(["migrate", str(path)]) == 2  # the first migration's backup is in the way
    assert "--force" in capsys.readouterr().err and read_checkpoint(path)["format"] == 1  # refused before writing
    assert mtsac(["migrate", "--force", str(path)]) == 0 and load_checkpoint(path, agent="mtsac")["step"] == 3
    # a file with these legacy objects that claims a later format is refused
    torch.save({**payload, "format": 2}, tmp_path / "claims2.pt")
    with pytest.raises(MigrationError, match="only checkpoints of format 1 may hold, and has format 2"):
        plan_migration(tmp_path / "claims2.pt", MIGRATION)
    with pytest.raises(MigrationError, match=r"is a checkpoint of agent 'mtsac': run `mtsac migrate"):
        plan_migration(path, WM3C_MIGRATION)
