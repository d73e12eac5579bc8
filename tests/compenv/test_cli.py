"""The compenv command: each subcommand end to end, and its errors."""

from __future__ import annotations

import subprocess
import sys

import pytest

from compenv.cli import main


def test_list_shows_tokens_and_kinds(capsys):
    assert main(["list", "--split", "wm3c", "--phase", "test"]) == 0
    out = capsys.readouterr().out
    assert "handle-press-side" in out and "verb=press-side, object=handle" in out and "novel" in out
    assert out.strip().endswith("9 tasks")
    assert main(["list", "--verb", "open", "--family", "metaworld"]) == 0
    assert capsys.readouterr().out.strip().endswith("5 tasks")


def test_list_rejects_unknown_tokens_with_a_suggestion(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["list", "--object", "dor"])
    assert exit_info.value.code == 2
    assert "unknown object token 'dor'. Did you mean 'door'" in capsys.readouterr().err


def test_render_grid_of_a_split(tiny_split, tmp_path, capsys):
    out = tmp_path / "grid.png"
    assert main(["render", "--grid", str(out), "--split", str(tiny_split), "--size", "48", "--columns", "3"]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 5000
    assert "wrote" in capsys.readouterr().out


def test_console_script_has_help_for_each_subcommand():
    for sub in ("list", "show", "check-split", "eval", "report", "render", "demo"):
        proc = subprocess.run(
            [sys.executable, "-m", "compenv.cli", sub, "--help"], capture_output=True, text=True, timeout=60
        )
        assert proc.returncode == 0 and "usage: compenv" in proc.stdout, proc.stderr


def test_eval_then_report_end_to_end(tiny_split, tmp_path, capsys):
    out = tmp_path / "results" / "expert.json"
    args = ["eval", "--agent", "expert", "--split", str(tiny_split), "--phase", "all", "--episodes", "1"]
    assert main([*args, "--env", "obs_mode=state", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "door-open" in text and "compositional gap" in text and out.is_file()
    seed1 = tmp_path / "results" / "expert-1.json"
    assert main([*args, "--seed", "1", "--env", "obs_mode=state", "--out", str(seed1)]) == 0
    assert main(["report", str(out), str(seed1), "--out", str(tmp_path / "report")]) == 0
    for name in ("report.md", "report.json", "heatmap.png", "tasks.png", "tokens.png"):
        assert (tmp_path / "report" / name).stat().st_size > 100
    assert "seeds: 0, 1" in (tmp_path / "report" / "report.md").read_text()


def test_eval_errors_are_clear(tiny_split, capsys):
    with pytest.raises(SystemExit):
        main(["eval", "--agent", "nobody", "--split", str(tiny_split), "--env", "obs_mode=state"])
    assert "agent spec 'nobody' is not one of random, expert" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["eval", "--agent", "random", "--split", str(tiny_split), "--env", "obs_mode"])
    assert "--env expects KEY=VALUE, got 'obs_mode'" in capsys.readouterr().err


def test_eval_tasks_restricts_the_phase_and_names_a_task_outside_it(tiny_split, tmp_path, capsys):
    import json

    out = tmp_path / "one.json"
    args = ["eval", "--agent", "random", "--split", str(tiny_split), "--phase", "train", "--episodes", "1"]
    assert main([*args, "--tasks", "window-open", "--env", "obs_mode=state", "--out", str(out)]) == 0
    assert {e["task"] for e in json.loads(out.read_text())["episodes"]} == {"window-open"}
    capsys.readouterr()
    with pytest.raises(SystemExit):
        main([*args, "--tasks", "window-open,door-open", "--env", "obs_mode=state"])
    assert "not train tasks of split 'tiny': ['door-open']" in capsys.readouterr().err


@pytest.mark.slow
def test_report_refuses_mixed_splits(tiny_split, tmp_path, capsys):
    import compenv

    a = compenv.evaluate("expert", tiny_split, phase="test", episodes=1, progress=False, obs_mode="state")
    one = compenv.load_split("wm3c").test[:1]  # one task of another split is enough to be refused
    b = compenv.evaluate("expert", "wm3c", phase="test", tasks=one, episodes=1, progress=False, obs_mode="state")
    a.to_json(tmp_path / "a.json")
    b.to_json(tmp_path / "b.json")
    with pytest.raises(SystemExit):
        main(["report", str(tmp_path / "a.json"), str(tmp_path / "b.json"), "--out", str(tmp_path / "r")])
    assert "cannot merge reports of different splits" in capsys.readouterr().err
    assert not (tmp_path / "r" / "report.md").exists()


def test_show_and_render_video(tmp_path, capsys):
    frame = tmp_path / "card.png"
    assert main(["show", "coffee-button", "--frame", str(frame), "--size", "64"]) == 0
    out = capsys.readouterr().out
    assert "verb=press" in out and "object=coffee-button" in out and "split wm3c: novel" in out
    assert frame.stat().st_size > 1000
    video = tmp_path / "reach.gif"
    assert main(["render", "reach", "--video", str(video), "--agent", "expert", "--size", "32"]) == 0
    assert "success True" in capsys.readouterr().out and video.stat().st_size > 1000


def test_comma_lists_of_the_command_lines_drop_blanks_and_give_none_when_empty():
    from compenv._checks import comma_list

    assert comma_list(" door-open, faucet-close,,") == ["door-open", "faucet-close"]
    assert comma_list(None) is None and comma_list(" , ") is None
