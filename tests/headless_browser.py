"""A page opened in a real headless Chromium (Debian's ``chromium``): its console messages and a screenshot.

Used by the tests of the HTML report and the leaderboard. Chromium's ``--enable-logging=stderr
--v=0`` writes every console message (``console.error``, uncaught exceptions) as a ``CONSOLE``
line; ``--screenshot`` writes the first window-full of the page as PNG.
"""

from __future__ import annotations

import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

NAMES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
#: Why a test that needs the browser skips where there is none.
MISSING = (
    "no Chromium found (looked for " + ", ".join(NAMES) + "): install Debian's package, "
    "apt-get install chromium (.ci/run does on a fresh clone)"
)


def find_chromium() -> str | None:
    """The path of a Chromium on ``PATH``, or ``None``."""
    return next((p for p in map(shutil.which, NAMES) if p), None)


def open_page(path: Path, width: int = 1300, height: int = 1000, timeout: float = 180) -> tuple[list[str], np.ndarray]:
    """Load ``path`` in headless Chromium: its console lines and the screenshot (``(height, width, 3)`` uint8)."""
    from matplotlib import image

    binary = find_chromium()
    assert binary, MISSING
    with tempfile.TemporaryDirectory() as tmp:
        shot = Path(tmp) / "shot.png"
        result = subprocess.run(
            [
                binary,
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--no-first-run",
                "--hide-scrollbars",
                f"--user-data-dir={tmp}/profile",
                "--enable-logging=stderr",
                "--v=0",
                f"--window-size={width},{height}",
                f"--screenshot={shot}",
                path.resolve().as_uri(),
            ],
            capture_output=True,
            text=True,
            timeout=timeout,
        )
        assert shot.exists(), f"chromium wrote no screenshot (exit {result.returncode}): {result.stderr[-2000:]}"
        pixels = (image.imread(shot)[..., :3] * 255).round().astype(np.uint8)
    console = [line for line in result.stderr.splitlines() if ":CONSOLE" in line]
    return console, pixels


def dump_dom(path: Path, timeout: float = 180) -> str:
    """The page's DOM after its scripts ran (``--dump-dom``)."""
    binary = find_chromium()
    assert binary, MISSING
    with tempfile.TemporaryDirectory() as tmp:
        result = subprocess.run(
            [binary, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run", f"--user-data-dir={tmp}/profile",
             "--dump-dom", path.resolve().as_uri()],
            capture_output=True, text=True, timeout=timeout,
        )  # fmt: skip
    assert result.returncode == 0, result.stderr[-2000:]
    return result.stdout


def hex_rgb(colour: str) -> np.ndarray:
    return np.array([int(colour[i : i + 2], 16) for i in (1, 3, 5)])


def near(pixels: np.ndarray, colour: str, tolerance: int = 12) -> np.ndarray:
    """The mask of ``pixels`` within ``tolerance`` (per channel) of ``colour`` (``#hex``)."""
    return np.all(np.abs(pixels.astype(int) - hex_rgb(colour)) <= tolerance, axis=-1)
