"""The record file of an evaluation: each finished episode appended as it ends, so an interruption loses none;
and SIGTERM read as an interrupt, so that it ends an evaluation as cleanly as Ctrl-C.

A JSON-lines file: the first line says what evaluation writes it (:data:`RECORD_FORMAT`, split
digest, agent, environment settings, seed, run, tasks, episodes per task), each further line is
one :class:`~compenv.eval.report.EpisodeRecord`, flushed as soon as the episode ends.
``evaluate(..., record=PATH, resume=True)`` reads it back and runs only the episodes it lacks; a
last line cut short by a kill is left out (that episode runs again).
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import threading
from collections.abc import Iterator
from dataclasses import asdict
from pathlib import Path
from typing import Any

from compenv.eval.records import EpisodeRecord, ReportError, episode_from_dict

RECORD_FORMAT = "compenv-episodes/1"
#: The header entries that must agree for a record file to be resumed by an evaluation.
MUST_MATCH = ("split", "digest", "agent", "privileged", "env_kwargs", "seed", "run", "tasks")
#: Header entries checked only when the file has them (record files written before agents had them).
MUST_MATCH_IF_RECORDED = ("agent_name", "agent_fingerprint")


class RecordExistsError(FileExistsError, ValueError):
    """A record file exists where a fresh evaluation would start one (resume it, or give another path)."""


class EvaluationInterrupted(KeyboardInterrupt):
    """An evaluation ended by Ctrl-C or SIGTERM; ``kept`` of ``total`` episodes are in ``record`` (if any)."""

    def __init__(self, signal_name: str, kept: int, total: int, record: Path | None):
        self.signal_name, self.kept, self.total, self.record = signal_name, kept, total, record
        super().__init__(self.summary())

    def summary(self) -> str:
        """One line: what ended the evaluation and what was kept."""
        if self.record is None:
            return (
                f"evaluation interrupted ({self.signal_name}): {self.kept} of {self.total} episodes had finished; "
                "nothing was kept (give a record file, compenv eval --out, to keep them)"
            )
        return (
            f"evaluation interrupted ({self.signal_name}): {self.kept} of {self.total} episodes kept in "
            f"{self.record}; the same command with --resume (resume=True) runs only the missing ones"
        )


def read_record(path: Path) -> tuple[dict[str, Any], list[EpisodeRecord]]:
    """The header and the episodes of a record file; a last line cut short (a kill mid-write) is left out."""
    lines = path.read_text().split("\n")
    try:
        header = json.loads(lines[0])
    except json.JSONDecodeError:
        header = None
    if not isinstance(header, dict) or header.get("format") != RECORD_FORMAT:
        raise ReportError(f"{path}: not a compenv record file (its first line is not a {RECORD_FORMAT!r} header)")
    records = []
    numbered = [(n, line) for n, line in enumerate(lines[1:], start=2) if line.strip()]
    for i, (number, line) in enumerate(numbered):
        try:
            data = json.loads(line)
        except json.JSONDecodeError as err:
            if i == len(numbered) - 1:
                break  # the last line, cut short by a kill: that episode runs again
            raise ReportError(f"{path}, line {number}: not valid JSON ({err})") from None
        records.append(episode_from_dict(data, f"{path}, line {number}"))
    return header, records


class EpisodeLog:
    """An open record file: :meth:`append` writes one episode and flushes it."""

    def __init__(self, path: str | os.PathLike, header: dict[str, Any], resume: bool):
        self.path = Path(path)
        self.header = {"format": RECORD_FORMAT, **header}
        self.records: list[EpisodeRecord] = []
        if self.path.exists() and not resume:
            raise RecordExistsError(
                f"record file {str(self.path)!r} exists (episodes of an earlier evaluation): resume it with "
                "resume=True (compenv eval --resume), or give another path"
            )
        if self.path.is_dir():
            raise IsADirectoryError(f"record file {str(self.path)!r} is a directory")
        if self.path.exists():
            found, self.records = read_record(self.path)
            self._check(found)
            self._file = self.path.open("a")
            if not self.path.read_text().endswith("\n"):
                self._file.write("\n")  # after a line cut short: the next episode starts on a line of its own
        else:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = self.path.open("x")
            self._file.write(json.dumps(self.header) + "\n")
        self._file.flush()

    def _check(self, found: dict[str, Any]) -> None:
        for key in (*MUST_MATCH, *(k for k in MUST_MATCH_IF_RECORDED if k in found)):
            if found.get(key) != self.header.get(key):
                raise ReportError(
                    f"record file {str(self.path)!r} was written by another evaluation: its {key} is "
                    f"{found.get(key)!r}, this evaluation's {self.header.get(key)!r}; resume it with the same "
                    "agent, split, tasks, seed, run and environment settings, or give another path"
                )

    def done(self) -> set[tuple[str, int]]:
        """The (task, episode) pairs the file holds."""
        return {(r.task, r.episode) for r in self.records}

    def append(self, record: EpisodeRecord) -> None:
        """Write one finished episode and flush it to the file."""
        self._file.write(json.dumps(asdict(record)) + "\n")
        self._file.flush()
        self.records.append(record)

    def close(self) -> None:
        self._file.close()


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised as an interrupt so that the evaluation ends as on Ctrl-C."""


@contextlib.contextmanager
def signals_as_interrupts() -> Iterator[None]:
    """SIGTERM raises :class:`Terminated` while the evaluation runs (in the main thread; elsewhere nothing)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def terminated(signum: int, frame: Any) -> None:
        raise Terminated("SIGTERM")

    before = signal.signal(signal.SIGTERM, terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, before)
