"""Run folders of earlier versions (``data/old-runs/``, see its README) are refused by the loaders, naming
``AGENT migrate``; the migration lists what it would change, rewrites them keeping backups, and then
they load, act and stamp as their own reports say; their reports load unchanged."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from project_paths import DATA

import compenv
from agents.common import CheckpointError, RunDir, RunDirError
from agents.common.checkpoint import FORMAT_VERSION
from agents.common.migrate import read_checkpoint
from agents.common.run import RUN_FORMAT

OLD = DATA / "old-runs"


def _copy(name: str, tmp_path: Path) -> Path:
    folder = tmp_path / name
    shutil.copytree(OLD / name, folder)
    return folder


def _files(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_an_old_wm3c_run_folder_is_refused_then_migrated_and_loads_with_its_reports_stamp(tmp_path, capsys):
    from agents.wm3c.agent import load_agent
    from agents.wm3c.cli import main as wm3c

    folder = _copy("wm3c-flat", tmp_path)
    before = _files(folder)
    with pytest.raises(CheckpointError, match=r"format 1 did: run `wm3c migrate .*checkpoint\.pt`"):
        load_agent(folder)
    with pytest.raises(RunDirError, match=r"run folder of format 1, an older layout.*run `wm3c migrate "):
        RunDir.open(folder)
    assert wm3c(["migrate", "--dry-run", str(folder)]) == 0
    listed = capsys.readouterr().out
    for name in ("config.yaml", "checkpoint.pt", "run.json"):
        assert f"would rewrite {folder / name}" in listed, listed
    assert _files(folder) == before  # a dry run writes nothing
    assert wm3c(["migrate", str(folder)]) == 0
    for name in ("config.yaml", "checkpoint.pt", "run.json"):
        assert (folder / f"{name}.bak").read_bytes() == before[name]  # each original kept
    run = RunDir.open(folder, agent="wm3c")
    assert run.info()["format"] == RUN_FORMAT and "model" in run.config()
    assert read_checkpoint(run.checkpoint_path)["format"] == FORMAT_VERSION
    agent = load_agent(folder)
    old_report = compenv.Report.from_json(folder / "evals" / "step000000312-test.json")
    assert agent.describe() == old_report.stamp["agent"]  # its new evaluations merge with the old ones
    env = compenv.make("synth-000")
    obs, _ = env.reset(seed=0)
    env.close()
    agent.reset("synth-000")
    assert np.all(np.isfinite(np.asarray(agent.act(obs), dtype=float)))
    assert wm3c(["migrate", str(folder)]) == 0 and "up to date" in capsys.readouterr().out


def test_an_old_mtsac_run_folder_is_refused_then_migrated_and_loads_with_its_reports_stamp(tmp_path, capsys):
    from agents.mtsac.agent import load_agent
    from agents.mtsac.cli import main as mtsac
    from agents.wm3c.cli import main as wm3c

    folder = _copy("mtsac-format1", tmp_path)
    arrays = {"pixels": np.arange(6).reshape(2, 3), "final_pixels": np.ones(2), "pending_pixels": np.zeros(1),
              "tokens": np.arange(2), "checkpoint_step": np.asarray(200)}  # fmt: skip
    np.savez(folder / "replay.npz", **arrays)  # a replay of the names before the observations' rename
    before = _files(folder)
    with pytest.raises(RunDirError, match=r"run `mtsac migrate "):
        load_agent(folder)
    assert wm3c(["migrate", str(folder)]) == 2  # another agent's folder: named, nothing written
    assert "run `mtsac migrate" in capsys.readouterr().err and _files(folder) == before
    assert mtsac(["migrate", str(folder)]) == 0
    with np.load(folder / "replay.npz") as replay:
        assert sorted(replay.files) == ["checkpoint_step", "final_observations", "observations", "pending_observations",
                                        "tokens"]  # fmt: skip
        np.testing.assert_array_equal(replay["observations"], arrays["pixels"])
    agent = load_agent(folder)
    report = compenv.Report.from_json(folder / "eval" / "test.json")
    assert agent.describe() == report.stamp["agent"]
    assert json.loads((folder / "run.json").read_text())["format"] == RUN_FORMAT
