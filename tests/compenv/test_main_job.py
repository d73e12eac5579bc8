"""The main jobs run for real at a small size, and the commands' exit codes.

``compenv demo`` (the README's main job) runs through its command line on a four-task split (one
episode per task and agent; the demo's own split, wm3c, has 27 tasks); ``mtsac adapt-all``
fine-tunes a tiny trained run on each of its test tasks. Each checks values inside what it wrote.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys

import pytest

import compenv.demo
from agents.mtsac import cli as mtsac_cli
from compenv.cli import main as compenv_main
from compenv.tasks.splits import load_split

DEMO_SPLIT = """
name: demo-tiny
family: metaworld
train: [door-close, window-open]
test:
  - {task: door-open, kind: recombination}
  - {task: drawer-close, kind: novel, novel: {object: drawer}}
"""


@pytest.mark.slow
def test_compenv_demo_runs_the_main_job(write_split, tmp_path, monkeypatch, capsys):
    path = write_split(DEMO_SPLIT, name="demo.yaml")
    asked = []

    def small_split(name):
        asked.append(name)
        return load_split(path)

    monkeypatch.setattr(compenv.demo, "load_split", small_split)
    out = tmp_path / "demo"
    assert compenv_main(["demo", "--out", str(out), "--episodes", "1"]) == 0
    assert asked == ["wm3c"]  # the demo's own split, replaced here by the small one
    text = capsys.readouterr().out
    grid = out / "demo-tiny_tasks.png"
    assert grid.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and grid.stat().st_size > 5000
    reports = {agent: json.loads((out / agent / "report.json").read_text()) for agent in ("expert", "random")}
    for agent, data in reports.items():
        assert [e["task"] for e in data["episodes"]] == ["door-close", "window-open", "door-open", "drawer-close"]
        assert all(e["length"] == 250 for e in data["episodes"])  # 500 simulator steps, action repeat 2
        for name in ("report.md", "tasks.png", "tokens.png", "heatmap.png"):
            assert (out / agent / name).stat().st_size > 100, (agent, name)
    expert = reports["expert"]["summary"]["aggregates"]
    random = reports["random"]["summary"]["aggregates"]
    # Meta-World's scripted policies solve these four tasks; random actions solve none of them
    assert expert["train"]["mean"] == 1.0 and expert["recombination"]["mean"] == 1.0 and expert["novel"]["mean"] == 1.0
    assert random["train"]["mean"] == 0.0
    # the closing table prints each agent's group means, as in the reports
    for agent, agg in (("expert", expert), ("random", random)):
        row = re.search(rf"^{agent}\s+([\d.]+)\s+([\d.]+)\s+([\d.]+)\s*$", text, re.M)
        assert row, text[-800:]
        printed = [float(v) for v in row.groups()]
        assert printed == pytest.approx([agg[g]["mean"] for g in ("train", "recombination", "novel")], abs=0.005)


@pytest.fixture(scope="module")
def mtsac_run(tmp_path_factory):
    """A tiny MT-SAC run (40 env steps with updates) whose split has two test tasks; from the state vector,
    as the commands' pixel path is tested in tests/agents/mtsac (rendering would be most of the time here)."""
    out = tmp_path_factory.mktemp("mtsac-main") / "run"
    overrides = [
        "obs_mode=state",
        "learning_starts=20",
        "log_every=20",
        "checkpoint_every=40",
        "eval_every=0",
        "test_tasks=[door-open,faucet-close]",
    ]
    args = ["train", "--split", "wm3c", "--preset", "tiny", "--steps", "40", "--out", str(out)]
    assert mtsac_cli.main(args + [a for s in overrides for a in ("--set", s)]) == 0
    return out


def test_mtsac_adapt_all_fine_tunes_every_test_task(mtsac_run, capsys):
    args = ["adapt-all", "--checkpoint", str(mtsac_run), "--steps", "30", "--budgets", "0", "30", "--episodes", "1"]
    assert mtsac_cli.main(args) == 0
    out = mtsac_run / "adapt" / "all"  # the default folder of several tasks
    data = json.loads((out / "adaptation.json").read_text())
    assert data["adapted"] is True and data["budgets"] == [0, 30]
    assert set(data["curves"]) == {"door-open", "faucet-close"}
    for task, rows in data["curves"].items():
        assert [r["budget"] for r in rows] == [0, 30], task
        assert all(r["episodes"] == 1 and r["success"] in (0.0, 1.0) for r in rows), rows
    # the printed AUCs are the report's, and each is the trapezoid of its two points
    text = capsys.readouterr().out
    printed = json.loads(text[text.rindex('{\n  "auc"') :])
    auc = data["auc"]
    assert printed["auc"] == pytest.approx(auc)
    for task, rows in data["curves"].items():
        assert auc[task] == pytest.approx((rows[0]["success"] + rows[1]["success"]) / 2)
    assert "door-open" in (out / "adaptation.md").read_text()


# ----------------------------------------------------------------------------- exit codes
@pytest.mark.parametrize(
    "argv, message",
    [
        (["demo", "--episodes", "x"], "invalid int value: 'x'"),
        (["frobnicate"], "invalid choice: 'frobnicate'"),
        (["list", "--object", "dor"], "unknown object token 'dor'"),
    ],
)
def test_compenv_usage_errors_exit_with_code_2(argv, message, capsys):
    with pytest.raises(SystemExit) as exit_info:
        compenv_main(argv)
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err


def test_compenv_help_exits_with_code_0(capsys):
    with pytest.raises(SystemExit) as exit_info:
        compenv_main(["demo", "--help"])
    assert exit_info.value.code == 0
    assert "--episodes" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv, message",
    [
        (["adapt-all", "--checkpoint", "run"], "the following arguments are required: --steps"),
        (["adapt-all", "--checkpoint", "run", "--steps", "ten"], "invalid int value: 'ten'"),
        (["train", "--out", "x", "--preset", "huge"], "invalid choice: 'huge'"),
    ],
)
def test_mtsac_usage_errors_exit_with_code_2(argv, message, capsys):
    with pytest.raises(SystemExit) as exit_info:
        mtsac_cli.main(argv)
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err


def test_mtsac_errors_return_code_2_from_the_console_script(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "agents.mtsac.cli", "adapt-all", "--checkpoint", str(tmp_path / "none"), "--steps", "5"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    assert proc.stderr.startswith("mtsac adapt-all: error:") and "none" in proc.stderr


def test_mtsac_adapt_all_refuses_budgets_past_its_steps(mtsac_run, capsys):
    args = ["adapt-all", "--checkpoint", str(mtsac_run), "--steps", "10", "--budgets", "0", "20"]
    assert mtsac_cli.main(args) == 2
    assert "--steps must be >= 1 and the largest of --budgets, got 10 and [0, 20]" in capsys.readouterr().err
