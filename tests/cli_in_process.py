"""Run a console script's ``main`` in the test's own process, as ``subprocess.run`` would report it.

A training command started as a subprocess spends about two CPU seconds importing torch before it
does anything; the test process has it imported already. Use this where the test is about what the
command does, and a real subprocess where it is about the process (a kill, a signal, the exit of
the interpreter, what an uncaught error prints).
"""

from __future__ import annotations

import contextlib
import io
import subprocess
from collections.abc import Callable, Sequence


def run_main(main: Callable[[list[str]], int | None], argv: Sequence[str]) -> subprocess.CompletedProcess:
    """``main(argv)`` with stdout and stderr captured; its return value (or ``SystemExit``'s code) as
    the return code."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(list(argv))
        except SystemExit as exit_:  # argparse's usage errors and --help
            code = exit_.code if isinstance(exit_.code, int) else (0 if exit_.code is None else 1)
    return subprocess.CompletedProcess(list(argv), int(code or 0), out.getvalue(), err.getvalue())
