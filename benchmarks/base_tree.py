"""Another commit's code beside this tree's, for the benchmarks that time the two side by side."""

from __future__ import annotations

import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def extract_tree(commit: str, dest: Path, paths: tuple[str, ...]) -> Path:
    """``paths`` (folders of the repository) as they are at ``commit``, extracted under ``dest`` with
    ``git archive``; ``dest``, which the caller then puts first on ``PYTHONPATH``."""
    dest.mkdir(parents=True, exist_ok=True)
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", commit, *paths], capture_output=True)
    if archive.returncode != 0:
        raise SystemExit(f"git archive {commit} failed: {archive.stderr.decode().strip()}")
    subprocess.run(["tar", "-x", "-C", str(dest)], input=archive.stdout, check=True)
    return dest
