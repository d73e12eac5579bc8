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
    for sub in ("list", "check-split", "render", "demo"):
        proc = subprocess.run(
            [sys.executable, "-m", "compenv.cli", sub, "--help"], capture_output=True, text=True, timeout=60
        )
        assert proc.returncode == 0 and "usage: compenv" in proc.stdout, proc.stderr
