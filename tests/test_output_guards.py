"""Every command that writes refuses, before any work, an output path it would lose results to or
overwrite someone else's files in (compenv.io.check_output), unless told (--force, --resume)."""

from __future__ import annotations

import importlib
import os

import pytest
from cli_in_process import run_main

from compenv.cli import DEMO_FILES, EXPERIMENT_FILES, REPORT_FILES
from compenv.cli import main as _compenv_main
from compenv.io import OutputError, check_output

FOREIGN = {"README.md": "my notes\n", "results.md": "my results\n", "config.yaml": "mine: 1\n", "metrics.csv": "a\n1\n"}


def compenv_main(argv):
    """``compenv`` 's exit status (errors leave through argparse's SystemExit)."""
    try:
        return _compenv_main(argv)
    except SystemExit as stop:
        return stop.code


def _foreign_folder(path):
    path.mkdir(parents=True, exist_ok=True)
    for name, text in FOREIGN.items():
        (path / name).write_text(text)
    return path


def _untouched(path):
    return all((path / name).read_text() == text for name, text in FOREIGN.items())


# ------------------------------------------------------------------------------ the guard
def test_the_guard_refuses_paths_under_files_and_files_where_folders_go(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(OutputError, match=r"--out '.*file/sub/r.json' cannot be written: '.*file' is a file"):
        check_output(tmp_path / "file" / "sub" / "r.json", folder=False)
    with pytest.raises(OutputError, match=r"--out '.*file' is a file; give a folder path"):
        check_output(tmp_path / "file")
    with pytest.raises(OutputError, match=r"--frame '.*' is a folder; give a file path"):
        check_output(tmp_path, folder=False, option="--frame")
    with pytest.raises(OutputError, match=r"exists; pass --force to replace it"):
        check_output(tmp_path / "file", folder=False)
    assert check_output(tmp_path / "file", folder=False, force=True) == tmp_path / "file"
    assert check_output(tmp_path / "new" / "deeper") == tmp_path / "new" / "deeper"  # made later, by the writer
    assert not (tmp_path / "new").exists()  # the check writes nothing
    if os.geteuid() != 0:  # root may write anywhere
        locked = tmp_path / "locked"
        locked.mkdir(mode=0o500)
        with pytest.raises(OutputError, match="is not writable"):
            check_output(locked / "out")


def test_the_guard_names_files_a_command_did_not_write(tmp_path):
    folder = _foreign_folder(tmp_path / "d")
    names = r"\(README.md, config.yaml, metrics.csv, results.md\)"
    with pytest.raises(OutputError, match=r"holds files this command did not write " + names):
        check_output(folder, marker="experiment.yaml", own=EXPERIMENT_FILES[1])
    (folder / "experiment.yaml").write_text("x")  # now an experiment folder: its README.md and results.md are its own
    with pytest.raises(OutputError, match=r"did not write \(config.yaml, metrics.csv\); choose another --out"):
        check_output(folder, marker="experiment.yaml", own=EXPERIMENT_FILES[1])
    (folder / "config.yaml").unlink()
    (folder / "metrics.csv").unlink()
    assert check_output(folder, marker="experiment.yaml", own=EXPERIMENT_FILES[1]) == folder
    many = tmp_path / "many"
    many.mkdir()
    for i in range(9):
        (many / f"f{i}").write_text("")
    with pytest.raises(OutputError, match=r"\(f0, f1, f2, f3, f4, f5 and 3 more\)"):
        check_output(many)
    assert check_output(many, force=True) == many
    assert check_output(tmp_path / "empty") and check_output(_empty(tmp_path / "e"))


def _empty(path):
    path.mkdir()
    return path


@pytest.mark.parametrize(
    ("files", "marker"),
    [(REPORT_FILES, "report.json"), (DEMO_FILES, "expert"), (EXPERIMENT_FILES, "experiment.yaml")],
)
def test_each_command_folder_of_its_own_passes_and_a_foreign_file_in_it_does_not(tmp_path, files, marker):
    marker_name, own = files
    assert marker_name == marker
    folder = tmp_path / "out"
    folder.mkdir()
    (folder / marker).mkdir() if marker == "expert" else (folder / marker).write_text("{}")
    check_output(folder, marker=marker_name, own=own)
    (folder / "notes.txt").write_text("mine")
    with pytest.raises(OutputError, match=r"\(notes.txt\)"):
        check_output(folder, marker=marker_name, own=own)


# ------------------------------------------------------------------------------ the commands
def test_eval_out_under_a_file_is_refused_before_any_episode(tmp_path, monkeypatch, capsys):
    import compenv.eval.evaluation as evaluation

    def no_episode(*args, **kwargs):
        raise AssertionError("evaluate ran before the --out path was checked")

    monkeypatch.setattr(evaluation, "evaluate", no_episode)
    (tmp_path / "file").write_text("x")
    args = ["eval", "--agent", "random", "--split", "synthetic", "--phase", "test", "--episodes", "1"]
    assert compenv_main([*args, "--out", str(tmp_path / "file" / "report.json")]) == 2
    assert "'file' is a file, not a folder" in capsys.readouterr().err.replace(str(tmp_path) + "/", "")


def test_eval_out_refuses_to_replace_a_report_unless_forced(tmp_path, capsys):
    import compenv

    out = tmp_path / "report.json"
    args = ["eval", "--split", "synthetic", "--phase", "test", "--episodes", "1", "--out", str(out)]
    assert compenv_main(["eval", "--agent", "random", *args[1:]]) == 0
    before = out.read_text()
    assert compenv_main(["eval", "--agent", "planner", *args[1:]]) == 2
    assert "exists, with the record of its episodes" in capsys.readouterr().err
    out.with_name("report.episodes.jsonl").unlink()  # a report alone (written by another tool) is refused too
    assert compenv_main(["eval", "--agent", "planner", *args[1:]]) == 2
    assert "exists; pass --force to replace it" in capsys.readouterr().err
    assert out.read_text() == before  # the other agent's report is kept
    assert compenv_main(["eval", "--agent", "planner", *args[1:], "--force"]) == 0
    assert compenv.Report.from_json(out).stamp["agent"].startswith("planner")


def test_report_out_refuses_a_foreign_folder_and_rewrites_its_own(tmp_path, capsys):
    report = tmp_path / "r.json"
    assert compenv_main(["eval", "--agent", "random", "--split", "synthetic", "--phase", "test", "--episodes", "1",
                         "--out", str(report)]) == 0  # fmt: skip
    foreign = _foreign_folder(tmp_path / "foreign")
    assert compenv_main(["report", str(report), "--out", str(foreign)]) == 2
    assert "did not write (README.md, config.yaml, metrics.csv, results.md)" in capsys.readouterr().err
    assert _untouched(foreign) and not (foreign / "report.md").exists()
    own = tmp_path / "own"
    assert compenv_main(["report", str(report), "--out", str(own)]) == 0
    assert compenv_main(["report", str(report), "--out", str(own)]) == 0  # a rerun rewrites its own files
    assert compenv_main(["report", str(report), "--out", str(foreign), "--force"]) == 0
    assert (foreign / "report.md").exists() and (foreign / "README.md").read_text() == FOREIGN["README.md"]


def test_a_report_interrupted_while_drawing_reruns_into_its_folder(tmp_path, monkeypatch):
    import compenv.eval.plots as plots

    report = tmp_path / "r.json"
    assert compenv_main(["eval", "--agent", "random", "--split", "synthetic", "--phase", "test", "--episodes", "1",
                         "--out", str(report)]) == 0  # fmt: skip
    drawn = plots.task_bars

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(plots, "task_bars", interrupted)
    with pytest.raises(KeyboardInterrupt):
        compenv_main(["report", str(report), "--out", str(tmp_path / "out")])
    assert (tmp_path / "out" / "report.json").exists()  # the folder's marker, written first
    monkeypatch.setattr(plots, "task_bars", drawn)
    assert compenv_main(["report", str(report), "--out", str(tmp_path / "out")]) == 0
    assert (tmp_path / "out" / "tasks.png").exists()


def test_render_show_demo_and_experiment_refuse_before_any_work(tmp_path, capsys):
    (tmp_path / "grid.png").write_bytes(b"mine")
    assert compenv_main(["render", "--grid", str(tmp_path / "grid.png")]) == 2
    assert "--grid" in capsys.readouterr().err and (tmp_path / "grid.png").read_bytes() == b"mine"
    assert compenv_main(["render", "reach", "--video", str(tmp_path / "grid.png")]) == 2
    assert "--video" in capsys.readouterr().err and (tmp_path / "grid.png").read_bytes() == b"mine"
    assert compenv_main(["show", "reach", "--frame", str(tmp_path / "grid.png")]) == 2
    assert "--frame" in capsys.readouterr().err and (tmp_path / "grid.png").read_bytes() == b"mine"
    foreign = _foreign_folder(tmp_path / "foreign")
    for command in (["demo"], ["experiment", "smoke"]):
        assert compenv_main([*command, "--out", str(foreign)]) == 2
        assert "did not write (README.md, config.yaml, metrics.csv, results.md)" in capsys.readouterr().err
    assert _untouched(foreign) and sorted(p.name for p in foreign.iterdir()) == sorted(FOREIGN)


def _agent_cli(module, *args):
    """``python -m MODULE ARGS`` in this process (tests/cli_in_process.py), reported as by ``subprocess.run``."""
    return run_main(importlib.import_module(module).main, args)


@pytest.mark.slow
def test_training_commands_refuse_a_folder_of_other_files_unless_forced(tmp_path):
    foreign = _foreign_folder(tmp_path / "foreign")
    wm3c = ["agents.wm3c.cli", "train", "--split", "synthetic", "--tasks", "synth-000", "--preset", "tiny",
            "--set", "encoder=mlp", "--set", "eval_every=0", "--steps", "20", "--no-progress",
            "--out", str(foreign)]  # fmt: skip
    mtsac = ["agents.mtsac.cli", "train", "--preset", "tiny", "--steps", "20", "--out", str(foreign)]
    for args in (wm3c, mtsac):
        done = _agent_cli(*args)
        assert done.returncode == 2, done.stderr
        assert "did not write (README.md, config.yaml, metrics.csv, results.md)" in done.stderr
        assert "Traceback" not in done.stderr and _untouched(foreign)
    done = _agent_cli(*wm3c, "--force")
    assert done.returncode == 0, done.stderr
    assert (foreign / "run.json").exists() and (foreign / "README.md").read_text() == FOREIGN["README.md"]


def test_run_dir_refuses_foreign_files_and_takes_force(tmp_path):
    from agents.common import RunDir, RunDirError

    foreign = _foreign_folder(tmp_path / "run")
    with pytest.raises(RunDirError, match=r"did not write \(README.md, config.yaml, metrics.csv, results.md\)"):
        RunDir.create(foreign, agent="mtsac", config={"a": 1})
    run = RunDir.create(foreign, agent="mtsac", config={"a": 1}, force=True)
    assert run.config() == {"a": 1}  # --force: its own config.yaml replaces the one of the same name
    assert (foreign / "README.md").read_text() == FOREIGN["README.md"]
    RunDir.create(foreign, agent="mtsac", config={"a": 1}, resume=True)  # a run folder now: resumable


def test_adapt_refuses_a_foreign_out_folder_before_reading_the_checkpoint(tmp_path, capsys):
    from agents.wm3c.cli import main as wm3c_main

    foreign = _foreign_folder(tmp_path / "foreign")
    argv = ["adapt", "--checkpoint", str(tmp_path / "none"), "--task", "synth-012", "--steps", "1"]
    assert wm3c_main([*argv, "--out", str(foreign)]) == 2
    assert "did not write (README.md, config.yaml, metrics.csv, results.md)" in capsys.readouterr().err
    assert _untouched(foreign)
    (foreign / "adaptation.json").write_text("{}")  # an adaptation folder: its own files pass, the others do not
    for name in FOREIGN:
        (foreign / name).unlink()
    (foreign / "adaptation.md").write_text("")
    assert wm3c_main([*argv, "--out", str(foreign)]) == 2
    assert "does not exist" in capsys.readouterr().err  # past the guard, at the missing checkpoint


def test_wm3c_figure_commands_refuse_to_replace_a_file_before_reading_any_run(tmp_path, capsys):
    from agents.wm3c.cli import main as wm3c_main

    mine = tmp_path / "mine.png"
    mine.write_bytes(b"mine")
    runs = [str(tmp_path / "no-such-run")]  # never read: the output is checked first
    for argv in (
        ["plot", *runs, "--out", str(mine)],
        ["plot", *runs, "--out", str(tmp_path / "curves.png")],  # its per-task figure is the file
        ["summarize", *runs, "--out", str(tmp_path / "s.json"), "--figure", str(mine)],
        ["intervene", *runs, "reach", "push", "--out", str(mine)],
    ):
        if argv[0] == "plot" and "curves.png" in argv[-1]:
            (tmp_path / "curves-tasks.png").write_bytes(b"mine")
        assert wm3c_main(argv) == 2, argv
        assert "exists; pass --force" in capsys.readouterr().err
    assert mine.read_bytes() == b"mine" and (tmp_path / "curves-tasks.png").read_bytes() == b"mine"
    assert not (tmp_path / "s.json").exists()
