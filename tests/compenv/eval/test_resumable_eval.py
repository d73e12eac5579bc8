"""Evaluation that survives interruption (a real signal to a real evaluation); loose inputs to evaluations, reports."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from project_paths import ROOT

import compenv
from compenv.eval.plots import write_report
from compenv.eval.record_file import RecordExistsError
from compenv.eval.report import Report, ReportError

TASKS = ["synth-000", "synth-012"]  # a train task and a recombination: CompSynth steps fast
EPISODES = 40

#: An evaluation run as a user would (a guarded main), writing its record file: argv = record, mode, stepping.
SCRIPT = textwrap.dedent(
    f"""
    import sys
    import compenv
    from compenv.eval.evaluation import EvaluationInterrupted

    if __name__ == "__main__":
        record, mode, stepping, resume = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4] == "resume"
        try:
            report = compenv.evaluate(
                "planner", "synthetic", phase="all", tasks={TASKS!r}, episodes={EPISODES}, progress=False,
                vectorization_mode=mode, stepping=stepping, batched=stepping != "episodes", record=record,
                resume=resume,
            )
        except EvaluationInterrupted as stop:
            print(stop.summary(), file=sys.stderr)
            sys.exit(130)
        report.to_json(record + ".report.json")
    """
)


def _env() -> dict[str, str]:
    return dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1")


def _default_sigint() -> None:
    # a suite started in the background (`make test &`, nohup) inherits SIGINT ignored, and Python then
    # installs no Ctrl-C handler: the evaluation under test gets SIGINT as a terminal would send it
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _interrupt_when_recorded(cmd: list[str], record: Path, sig: int, after: int = 4) -> subprocess.CompletedProcess:
    """Start ``cmd``, send it ``sig`` once ``record`` holds ``after`` episodes, and wait for it to end."""
    proc = subprocess.Popen(
        cmd, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT, preexec_fn=_default_sigint
    )
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and proc.poll() is None:
        if record.exists() and len(record.read_text().splitlines()) > after:  # the header, then episodes
            break
        time.sleep(0.02)
    assert proc.poll() is None, f"the evaluation ended before it was interrupted: {proc.stderr.read()}"
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=120)
    return subprocess.CompletedProcess(cmd, proc.returncode, out, err)


def _uninterrupted(mode: str = "sync") -> Report:
    return compenv.evaluate(
        "planner", "synthetic", phase="all", tasks=TASKS, episodes=EPISODES, progress=False, vectorization_mode=mode
    )


@pytest.mark.slow
@pytest.mark.parametrize(("mode", "sig"), [("sync", signal.SIGINT), ("async", signal.SIGTERM)])
def test_compenv_eval_interrupted_keeps_its_episodes_and_resume_runs_only_the_missing(tmp_path, mode, sig):
    out = tmp_path / "r.json"
    record = tmp_path / "r.episodes.jsonl"
    args = ["eval", "--agent", "planner", "--split", "synthetic", "--phase", "all", "--tasks", ",".join(TASKS)]
    args += ["--episodes", str(EPISODES), "--mode", mode, "--out", str(out)]
    cmd = [sys.executable, "-m", "compenv.cli", *args]
    stopped = _interrupt_when_recorded(cmd, record, sig)
    name = "SIGINT" if sig == signal.SIGINT else "SIGTERM"
    assert stopped.returncode == (130 if sig == signal.SIGINT else 143), stopped.stderr
    assert "Traceback" not in stopped.stderr and not out.exists()
    last = stopped.stderr.strip().splitlines()[-1].split("\r")[-1]
    kept = len(record.read_text().splitlines()) - 1
    assert last.startswith(f"evaluation interrupted ({name}): {kept} of {len(TASKS) * EPISODES} episodes kept in")
    assert 4 <= kept < len(TASKS) * EPISODES
    again = subprocess.run([*cmd, "--resume"], env=_env(), capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert again.returncode == 0, again.stderr
    lines = record.read_text().splitlines()
    assert len(lines) - 1 == len(TASKS) * EPISODES  # the missing episodes only: none twice
    resumed = Report.from_json(out)
    assert resumed.episodes == _uninterrupted(mode).episodes and resumed.stamp["resumed"] is True
    refused = subprocess.run(cmd, env=_env(), capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert refused.returncode != 0 and "exists" in refused.stderr and "--resume" in refused.stderr
    assert "Traceback" not in refused.stderr


@pytest.mark.slow
def test_interrupted_worker_evaluation_resumes_to_the_same_report(tmp_path):
    """stepping="episodes" in spawned worker processes: the workers' finished episodes are kept too."""
    script = tmp_path / "evaluate_me.py"
    script.write_text(SCRIPT)
    record = tmp_path / "rec.jsonl"
    cmd = [sys.executable, str(script), str(record), "async", "episodes", "fresh"]
    stopped = _interrupt_when_recorded(cmd, record, signal.SIGINT)
    assert stopped.returncode == 130 and "Traceback" not in stopped.stderr, stopped.stderr
    assert "episodes kept in" in stopped.stderr.strip().splitlines()[-1]
    again = subprocess.run(
        [sys.executable, str(script), str(record), "async", "episodes", "resume"],
        env=_env(),
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=600,
    )
    assert again.returncode == 0, again.stderr
    resumed = Report.from_json(str(record) + ".report.json")
    assert resumed.episodes == _uninterrupted().episodes


def test_record_files_refuse_another_evaluation_and_forgive_a_cut_last_line(tmp_path):
    record = tmp_path / "rec.jsonl"
    kwargs = {"phase": "all", "tasks": TASKS[:1], "episodes": 3, "progress": False}
    full = compenv.evaluate("planner", "synthetic", record=record, **kwargs)
    with pytest.raises(RecordExistsError, match="exists .*resume=True"):
        compenv.evaluate("planner", "synthetic", record=record, **kwargs)
    with pytest.raises(ReportError, match="its seed is 0, this evaluation's 1"):
        compenv.evaluate("planner", "synthetic", record=record, resume=True, seed=1, **kwargs)
    lines = record.read_text().splitlines()
    record.write_text("\n".join(lines[:-1]) + "\n" + lines[-1][:20])  # the last episode cut short by a kill
    again = compenv.evaluate("planner", "synthetic", record=record, resume=True, **kwargs)
    assert again.episodes == full.episodes
    (tmp_path / "bad.jsonl").write_text('{"format": "something else"}\n')
    with pytest.raises(ReportError, match="not a compenv record file"):
        compenv.evaluate("planner", "synthetic", record=tmp_path / "bad.jsonl", resume=True, **kwargs)


def test_tasks_must_be_a_non_empty_list_of_names():
    with pytest.raises(
        TypeError, match=r"tasks must be a list of task names, got the single 'synth-000'.*\['synth-000'\]"
    ):
        compenv.evaluate("planner", "synthetic", phase="all", tasks="synth-000", progress=False)
    with pytest.raises(ValueError, match="tasks is empty"):
        compenv.evaluate("planner", "synthetic", phase="all", tasks=[], progress=False)


def _report_file(tmp_path, **change) -> Path:
    report = compenv.evaluate("planner", "synthetic", phase="all", tasks=TASKS, episodes=2, progress=False)
    data = report.to_dict()
    for key, value in change.items():
        data["episodes"][1][key] = value
    path = tmp_path / "report.json"
    path.write_text(json.dumps(data))
    return path


def test_loose_report_files_get_errors_naming_file_and_field(tmp_path):
    path = _report_file(tmp_path, success="yes")
    with pytest.raises(ReportError, match=r"report.json: episode 1: field 'success' is 'yes'; allowed: true, false"):
        Report.from_json(path)
    path = _report_file(tmp_path, task="synth-999")
    with pytest.raises(ReportError, match=r"episode 1 is of task 'synth-999', which the report's split does not list"):
        Report.from_json(path)
    path = _report_file(tmp_path, episode_return="12")
    with pytest.raises(ReportError, match=r"field 'episode_return' is '12'; allowed: a number"):
        Report.from_json(path)
    data = json.loads(path.read_text())
    data["episodes"] = []
    path.write_text(json.dumps(data))
    with pytest.raises(ReportError, match="the report has no episodes"):
        Report.from_json(path)


def test_a_report_with_no_episodes_writes_no_file(tmp_path):
    split = {"name": "s", "digest": "d", "family": "synthetic", "kinds": {}, "tokens": {}}
    with pytest.raises(ReportError, match="no episodes: nothing to write"):
        write_report(Report(split, []), tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_group_intervals_of_one_episode_per_task_are_not_computed_and_targets_judge_every_task(tmp_path):
    from compenv.cli import halfwidth_lines

    one = compenv.evaluate("planner", "synthetic", phase="all", tasks=TASKS, episodes=1, progress=False)
    agg = one.aggregates()
    assert all(v != v for v in agg["train"]["mean_ci"])  # NaN: not a point [x, x]
    train_line = next(line for line in one.table().splitlines() if line.startswith("train "))
    assert "mean" in train_line and "[-, -]" in train_line  # no point interval [x, x]
    assert "not computed" in one.table()
    text = halfwidth_lines(one, 0.05)
    assert "NOT met: 2 of 2 tasks" in text
    five = compenv.evaluate("planner", "synthetic", phase="all", tasks=TASKS, episodes=5, progress=False)
    assert all(v == v for v in five.aggregates()["train"]["mean_ci"])
    assert "met by every task" in halfwidth_lines(five, 1e6)
    with pytest.raises(ValueError, match="positive number, got -1"):
        five.halfwidths(-1)


def test_sigterm_is_caught_only_while_a_record_is_kept(tmp_path):
    """Without a record file nothing can be kept, so SIGTERM keeps its own meaning (a training loop's
    periodic evaluation is killed by it); with one, it ends the evaluation cleanly."""
    seen = []

    def agent(obs, info):
        seen.append(signal.getsignal(signal.SIGTERM))
        return 0

    before = signal.getsignal(signal.SIGTERM)
    compenv.evaluate(agent, "synthetic", phase="test", tasks=["synth-012"], episodes=1, progress=False)
    assert seen and all(h is before for h in seen)
    seen.clear()
    record = tmp_path / "r.episodes.jsonl"
    compenv.evaluate(agent, "synthetic", phase="test", tasks=["synth-012"], episodes=1, progress=False, record=record)
    assert seen and all(h is not before for h in seen)
    assert signal.getsignal(signal.SIGTERM) is before  # restored


def test_force_replaces_a_record_only_once_the_evaluation_is_checked(tmp_path, capsys):
    from compenv.cli import main as compenv_main

    out = tmp_path / "r.json"
    args = ["eval", "--agent", "planner", "--split", "synthetic", "--phase", "test", "--episodes", "1"]
    args += ["--out", str(out)]
    assert compenv_main(args) == 0
    record = tmp_path / "r.episodes.jsonl"
    kept = record.read_text()
    with pytest.raises(SystemExit):  # a bad setting after --force: refused before anything is replaced
        compenv_main([*args, "--force", "--env", "privileged=maybe"])
    assert record.read_text() == kept
    assert compenv_main([*args, "--force", "--seed", "1"]) == 0
    assert json.loads(record.read_text().splitlines()[0])["seed"] == 1  # replaced by the new evaluation
