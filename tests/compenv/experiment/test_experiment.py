"""``compenv experiment``: a smoke experiment on a local Ray (2 CPUs), a killed worker resumed from its
checkpoint, a rerun that does no work, and the experiment file's errors.

One experiment runs for the whole module (two agents, WM3C tiny and its DreamerV3-like ablation, x
two seeds, 200 env steps on two CompSynth tasks, adapted to one test task): while it runs, the Ray
worker of one training job is SIGKILLed once that job has written its step-100 checkpoint. The
numbers of the outputs are checked against values recomputed here from the agents' own report files.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

pytest.importorskip("ray")

from project_paths import ROOT

from compenv.experiment.spec import ExperimentError, load_experiment  # noqa: E402

BIN = Path(sys.executable).parent
TINY = {"encoder": "mlp", "log_every": 50, "checkpoint_every": 100}
SMOKE = {
    "name": "smoke-test",
    "split": "synthetic",
    "train_tasks": ["synth-002", "synth-011"],
    "test_tasks": ["synth-012"],
    "seeds": [1, 2],
    "train": {"steps": 200, "eval_every": 100, "eval_episodes": 2},
    "adapt": {"budgets": [0, 50], "episodes": 2},
    "resources": {"train": {"cpus": 1}, "adapt": {"cpus": 1}},
    "retries": 2,
    "agents": {
        "wm3c": {"kind": "wm3c", "preset": "tiny", "set": TINY, "adapt": "dynamics"},
        "dreamerv3": {"kind": "wm3c", "preset": "tiny", "set": {**TINY, "factorized": False}, "adapt": "full"},
    },
}
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def _command(config: Path, out: Path) -> list[str]:
    return [str(BIN / "compenv"), "experiment", str(config), "--out", str(out), "--cpus", "2"]


def _run_smoke(root: Path) -> dict:
    """Run the smoke experiment in ``root``, SIGKILLing one training job's Ray worker after its first checkpoint."""
    config = root / "smoke.yaml"
    config.write_text(yaml.safe_dump(SMOKE, sort_keys=False))
    out = root / "out"
    log = open(root / "run.log", "w")  # noqa: SIM115 - closed below
    proc = subprocess.Popen(_command(config, out), stdout=log, stderr=subprocess.STDOUT, env=ENV, text=True)
    killed: dict = {}
    try:
        deadline = time.monotonic() + 1200  # about 1.5 minutes on 2 idle cores; 15 under a load of 10
        while time.monotonic() < deadline and proc.poll() is None and not killed:
            for folder in (out / "jobs" / "train").glob("wm3c-s1-*"):
                ckpt, attempt = folder / "run" / "checkpoint.pt", folder / "attempt-1.json"
                if ckpt.exists() and attempt.exists():
                    record = json.loads(attempt.read_text())
                    killed = {
                        "folder": str(folder),
                        "time": time.time(),
                        "created": json.loads((folder / "run" / "run.json").read_text())["created"],
                        "record": record,
                    }
                    os.kill(record["worker_pid"], signal.SIGKILL)
                    break
            time.sleep(0.02)
        rc = proc.wait(timeout=1800)
    finally:
        if proc.poll() is None:
            proc.kill()
        log.close()
    text = (root / "run.log").read_text()
    if rc != 0:  # the log of every attempt of every job that did not finish, for the failure's message
        for attempt in sorted(out.glob("jobs/*/*/attempt-*.log")):
            if not (attempt.parent / "DONE.json").exists():
                text += f"\n--- {attempt.relative_to(out)}:\n" + attempt.read_text(errors="replace")[-1500:]
    return {"root": str(root), "config": str(config), "out": str(out), "log": text, "killed": killed, "rc": rc}


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    """The smoke experiment, run once per test session (pytest-xdist's workers share it through a lock)."""
    uid = os.environ.get("PYTEST_XDIST_TESTRUNUID")
    if uid is None:
        result = _run_smoke(tmp_path_factory.mktemp("experiment"))
    else:
        from filelock import FileLock

        root = tmp_path_factory.getbasetemp().parent / f"experiment-{uid}"
        with FileLock(f"{root}.lock"):
            if (root / "result.json").exists():
                result = json.loads((root / "result.json").read_text())
            else:
                root.mkdir(exist_ok=True)
                result = _run_smoke(root)
                (root / "result.json").write_text(json.dumps(result))
    assert result["rc"] == 0, result["log"][-6000:]
    assert result["killed"], (
        "the wm3c seed-1 training job wrote no checkpoint while the experiment ran:\n" + (result["log"][-2000:])
    )
    for key in ("root", "config", "out"):
        result[key] = Path(result[key])
    result["killed"]["folder"] = Path(result["killed"]["folder"])
    return result


def _episode_mean(path: Path, tasks: list[str]) -> float:
    """Mean over ``tasks`` of each task's mean episode return, read from the report file's records."""
    episodes = json.loads(path.read_text())["episodes"]
    return float(np.mean([np.mean([e["episode_return"] for e in episodes if e["task"] == t]) for t in tasks]))


def test_smoke_experiment_writes_the_numbers_of_its_runs(smoke):
    out = smoke["out"]
    plan = json.loads((out / "plan.json").read_text())
    assert [(j["kind"], j["agent"], j["seed"]) for j in plan if j["kind"] == "train"] == [
        ("train", "wm3c", 1),
        ("train", "wm3c", 2),
        ("train", "dreamerv3", 1),
        ("train", "dreamerv3", 2),
    ]
    assert len({j["digest"] for j in plan}) == 8  # 4 trainings + 4 adaptations, each its own config
    for job in plan:
        assert (Path(job["folder"]) / "DONE.json").exists()
        if job["kind"] == "adapt":  # each adaptation ran on its own training run's checkpoint
            train = next(t for t in plan if t["digest"] == job["depends"])
            assert job["argv"][job["argv"].index("--checkpoint") + 1] == str(Path(train["folder"]) / "run")
            assert ("--full" in job["argv"]) == (job["agent"] == "dreamerv3")
    results = json.loads((out / "results.json").read_text())
    for job in (j for j in plan if j["kind"] == "train"):
        run = Path(job["folder"]) / "run"
        assert job["agent"] == "wm3c" or "factorized=False" in job["argv"] or "factorized=false" in job["argv"]
        i = SMOKE["seeds"].index(job["seed"])
        train = results["training"][job["agent"]]["train"]
        final = _episode_mean(run / "evals" / "step000000200-train.json", SMOKE["train_tasks"])
        assert train["final"]["values"][i] == pytest.approx(final)
        first = _episode_mean(run / "evals" / "step000000100-train.json", SMOKE["train_tasks"])
        assert train["auc"]["values"][i] == pytest.approx((first + final) / 2)  # trapezoid over steps 100..200
        test = _episode_mean(run / "evals" / "step000000200-test.json", SMOKE["test_tasks"])
        assert results["training"][job["agent"]]["test"]["final"]["values"][i] == pytest.approx(test)
    for job in (j for j in plan if j["kind"] == "adapt"):
        curve = json.loads((Path(job["folder"]) / "run" / "adaptation.json").read_text())["curves"]["synth-012"]
        assert [r["budget"] for r in curve] == [0, 50]
        row = results["adaptation"][job["agent"]]["per_task"]["synth-012"]
        i = SMOKE["seeds"].index(job["seed"])
        assert row["auc"]["values"][i] == pytest.approx((curve[0]["score"] + curve[1]["score"]) / 2)
        assert row["final"]["values"][i] == pytest.approx(curve[1]["score"])
    for agent in ("wm3c", "dreamerv3"):
        vals = results["training"][agent]["train"]["final"]["values"]
        assert results["training"][agent]["train"]["final"]["mean"] == pytest.approx(np.mean(vals))
        assert results["training"][agent]["train"]["final"]["std"] == pytest.approx(np.std(vals, ddof=1))
        merged = json.loads((out / "reports" / agent / "report.json").read_text())
        assert sorted({e["run"] for e in merged["episodes"]}) == ["seed1", "seed2"]
        # 2 seeds x (2 train tasks + the 1 test task of the experiment) x 2 episodes
        assert len(merged["episodes"]) == 12
        assert {e["task"] for e in merged["episodes"]} == {"synth-002", "synth-011", "synth-012"}
    comparison = json.loads((out / "comparisons" / "wm3c-vs-dreamerv3" / "comparison.json").read_text())
    assert (comparison["x"], comparison["y"], comparison["units"]) == ("wm3c", "dreamerv3", "runs")
    assert 0.0 <= comparison["probability_of_improvement"] <= 1.0
    index = (out / "README.md").read_text()
    for name in ("training.png", "training-per-task.png", "adaptation.png", "adaptation-kinds.png", "aggregates.png"):
        assert (out / "figures" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f"figures/{name}" in index
    table = (out / "results.md").read_text()
    wm3c_auc = results["adaptation"]["wm3c"]["per_kind"]["recombination"]["auc"]
    assert f"{wm3c_auc['mean']:.3f} ± {wm3c_auc['std']:.3f}" in table


def test_a_killed_worker_is_retried_and_resumes_from_its_checkpoint(smoke):
    killed = smoke["killed"]
    folder: Path = killed["folder"]
    run = folder / "run"
    # the run went on from its step-100 checkpoint: what was written before the kill stays, the rest came after
    assert json.loads((run / "run.json").read_text())["created"] == killed["created"]
    assert (run / "evals" / "step000000100-train.json").stat().st_mtime < killed["time"]
    assert (run / "evals" / "step000000200-train.json").stat().st_mtime > killed["time"]
    steps = [json.loads(line)["step"] for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert steps == sorted(steps) and steps[-1] == 200
    attempts = [json.loads(p.read_text()) for p in sorted(folder.glob("attempt-*.json"))]
    assert [a["attempt"] for a in attempts] == [1, 2]
    assert attempts[0]["rc"] is None  # its worker died with it: no exit status was recorded
    assert attempts[1]["resume"] is True and attempts[1]["argv"][-1] == "--resume" and attempts[1]["rc"] == 0
    assert attempts[1]["worker_pid"] != killed["record"]["worker_pid"]
    # the jobs run at the priority of the command that started the local Ray, not Ray's 15 below it
    assert [a["niceness"] for a in attempts] == [os.nice(0)] * 2
    assert json.loads((folder / "DONE.json").read_text())["attempts"] == 2
    assert f"{folder.name}: retried (resuming from its checkpoint), attempt 2" in smoke["log"]
    assert not _alive(killed["record"]["pid"]), "the killed attempt's agent process outlived its worker"


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_a_rerun_does_no_work(smoke):
    out = smoke["out"]
    before = {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()}
    proc = subprocess.run(_command(smoke["config"], out), capture_output=True, text=True, env=ENV, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "8 done, 0 to run" in proc.stdout and "outputs: up to date" in proc.stdout
    assert "started" not in proc.stdout and "finished" not in proc.stdout
    after = {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()}
    changed = sorted(str(p.relative_to(out)) for p in after if before.get(p) != after[p])
    assert changed == [], f"a rerun wrote {changed}"
    assert not list(out.glob("jobs/*/*/attempt-3.json")) and len(list(out.glob("jobs/*/*/attempt-2.json"))) == 1


# ---------------------------------------------------------------------------------- the file's errors
def _write(tmp_path: Path, **changes) -> Path:
    data = json.loads(json.dumps(SMOKE))
    for key, value in changes.items():
        node = data
        *parents, last = key.split("__")
        for p in parents:
            node = node[p]
        if value is None:
            node.pop(last)
        else:
            node[last] = value
    path = tmp_path / "exp.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"seed": [1]}, r"unknown key 'seed' in the file \(did you mean 'seeds'\?\)"),
        (
            {"agents__wm3c__kind": "wm4c"},
            r"agents.wm3c.kind: unknown agent kind 'wm4c' \(did you mean 'wm3c'\?\); allowed: wm3c, mtsac",
        ),
        ({"agents__wm3c__preset": "tinny"}, r"unknown wm3c preset 'tinny' \(did you mean 'tiny'\?\)"),
        ({"agents__wm3c__adapt": "everything"}, r"wm3c adapts by dynamics, full, not 'everything'"),
        ({"agents__wm3c__set": {"steps": 5}}, r"'steps' is set by the experiment"),
        ({"agents__mtsac": {"kind": "mtsac", "preset": "tiny"}}, r"agent kind 'mtsac' runs on families metaworld"),
        (
            {
                "split": "wm3c",
                "train_tasks": ["button-press"],
                "test_tasks": None,
                "env": {"camera": "corner"},
                "agents": {"mtsac": {"kind": "mtsac", "preset": "tiny", "adapt": "full"}},
            },
            r"env: MT-SAC takes only the env settings obs_mode, size, action_repeat; got \['camera'\]",
        ),  # fmt: skip
        ({"split": "synthetik"}, r"split 'synthetik'"),
        ({"test_tasks": ["synth-011"]}, r"test_tasks: 'synth-011' is not a test task of split 'synthetic'"),
        ({"train_tasks": ["synth-999"]}, r"train_tasks: 'synth-999' is not a train task"),
        ({"adapt__budgets": [50, 10]}, r"adapt.budgets must be strictly increasing"),
        ({"adapt__budgets": [0]}, r"adapt.budgets must be strictly increasing with the last >= 1"),
        ({"train__steps": 0}, r"train.steps must be an integer >= 1, got 0"),
        ({"train__eval_every": 500}, r"train.eval_every \(500\) is above train.steps \(200\)"),
        ({"train__episodes": 3}, r"unknown key 'episodes' in train"),
        ({"seeds": [1, 1]}, r"seeds has a seed twice"),
        ({"resources__train": {"cpus": 0}}, r"resources.train.cpus must be a number > 0, got 0"),
        ({"resources__train": {"gpu": 1}}, r"unknown key 'gpu' in resources.train \(did you mean 'gpus'\?\)"),
        (
            {"agents__wm3c__compile": "fast"},
            r"agents.wm3c.compile must be one of auto, on, off, cudagraphs, got 'fast'",
        ),
        (
            {
                "split": "wm3c",
                "train_tasks": ["button-press"],
                "test_tasks": None,
                "agents": {"mtsac": {"kind": "mtsac", "preset": "tiny", "adapt": "full", "compile": "on"}},
            },
            r"agents.mtsac.compile: agent kind 'mtsac' has no compile setting",
        ),  # fmt: skip
    ],
)
def test_a_bad_experiment_file_is_an_error_naming_the_value(tmp_path, changes, message):
    with pytest.raises(ExperimentError, match=message):
        load_experiment(_write(tmp_path, **changes), check_configs=False)


def test_a_bad_override_fails_before_any_job_runs(tmp_path):
    path = _write(tmp_path, agents__wm3c__set={**TINY, "deterr": 8})
    proc = subprocess.run(
        [str(BIN / "compenv"), "experiment", str(path), "--out", str(tmp_path / "out")],
        capture_output=True, text=True, env=ENV, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 2
    assert "agents.wm3c: wm3c preset 'tiny'" in proc.stderr and "deterr" in proc.stderr
    assert not (tmp_path / "out").exists()


def test_a_bad_env_setting_fails_before_any_job_runs(tmp_path):
    with pytest.raises(
        ExperimentError, match=r"env \{'bogus_setting': 1\}: cannot make task 'synth-002'.*bogus_setting"
    ):
        load_experiment(_write(tmp_path, env={"bogus_setting": 1}))


def test_a_job_digest_covers_the_preset_values_not_only_its_name(tmp_path):
    from compenv.experiment.jobs import plan
    from compenv.experiment.spec import DRIVERS

    presets = yaml.safe_load((ROOT / "agents" / "wm3c" / "presets.yaml").read_text())
    assert presets["tiny"]["base"] == "paper"
    assert DRIVERS["wm3c"].preset_chain("tiny") == [presets["tiny"], presets["paper"]]
    jobs = plan(load_experiment(_write(tmp_path), check_configs=False), tmp_path / "out")
    train = next(j for j in jobs if j.kind == "train")
    assert train.config["preset_values"] == [presets["tiny"], presets["paper"]]


def test_an_agents_compile_reaches_its_training_command_and_its_jobs_digest(tmp_path):
    from compenv.experiment.jobs import plan

    def trains(path):
        return {
            j.agent: j for j in plan(load_experiment(path, check_configs=False), tmp_path / "out") if j.kind == "train"
        }

    before = trains(_write(tmp_path))
    path = _write(tmp_path, agents__wm3c__compile="on")
    path.write_text(path.read_text().replace("compile: 'on'", "compile: on"))  # bare YAML `on` reads as true
    assert "compile: on\n" in path.read_text()
    after = trains(path)
    argv = after["wm3c"].argv
    assert argv[argv.index("--compile") + 1] == "on"
    assert after["wm3c"].config["compile"] == "on" and after["wm3c"].digest != before["wm3c"].digest
    # an agent without the key: no switch, and the job digest it had before the key existed
    assert "--compile" not in after["dreamerv3"].argv and "compile" not in after["dreamerv3"].config
    assert after["dreamerv3"].digest == before["dreamerv3"].digest


def test_trainings_go_to_ray_seed_by_seed_before_any_adaptation(tmp_path):
    from compenv.experiment.jobs import plan
    from compenv.experiment.runner import submission_order

    exp = load_experiment(_write(tmp_path), check_configs=False)
    first, second = exp.agents  # the file's order (the test file is written with its keys sorted)
    jobs = plan(exp, tmp_path / "out")
    assert [(j.kind, j.agent, j.seed) for j in jobs[:2]] == [("train", first, 1), ("adapt", first, 1)]
    order = submission_order(exp, jobs)
    assert [(j.kind, j.agent, j.seed) for j in order[:4]] == [
        ("train", first, 1),
        ("train", second, 1),
        ("train", first, 2),
        ("train", second, 2),
    ]
    assert [j.kind for j in order[4:]] == ["adapt"] * 4 and sorted(map(id, order)) == sorted(map(id, jobs))


def test_shipped_experiments_are_valid_and_found_by_name():
    paper = load_experiment("paper", check_configs=False)
    assert paper.train["steps"] == 5_000_000 and paper.adapt["budgets"][-1] == 250_000
    assert paper.seeds == [1, 2, 3] and paper.adapt["episodes"] == 10 and paper.train["eval_episodes"] == 10
    assert len(paper.split.train) == 18 and len(paper.tested_tasks) == 9
    assert {a.adapt for n, a in paper.agents.items() if n != "wm3c"} == {"full"} and paper.agents[
        "wm3c"
    ].adapt == "dynamics"
    ablation = load_experiment("ablation5", check_configs=False)
    assert ablation.train_tasks == ["push", "faucet-open", "handle-pull", "door-lock", "drawer-open"]
    assert ablation.train["steps"] == 1_000_000
    assert ablation.agents["wm3c-mae"].preset == "paper-mae" and len(ablation.agents) == 6
    cpu = load_experiment("cpu", check_configs=False)
    assert cpu.seeds == [1, 2, 3] and cpu.env == {"obs_mode": "state"} and not cpu.warnings
    learn = load_experiment("cpu-300k", check_configs=False)
    assert learn.train_tasks == cpu.train_tasks and learn.test_tasks == cpu.test_tasks and not learn.warnings
    assert learn.seeds == [28, 29, 30, 31, 32] and learn.train["steps"] == 300_000
    assert {n: a.compile for n, a in learn.agents.items()} == {"wm3c": "on", "mtsac": "auto", "dreamerv3": "on"}


def test_without_ray_the_command_names_the_install(monkeypatch):
    from compenv.experiment import runner

    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` fails as when it is not installed
    with pytest.raises(RuntimeError, match=r"pip install 'ray>=2.40'"):
        runner.import_ray()
