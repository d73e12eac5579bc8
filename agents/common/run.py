"""Run folders and metric logs, shared by every agent.

A run folder holds::

    run.json         the folder's format (RUN_FORMAT), agent name, creation date, versions, command
                     line, the git commit of the code
    config.yaml      the full resolved config
    metrics.jsonl    one JSON object per logged row: {"step": ..., "<group>/<name>": ...}
    metrics.csv      the same rows as a table (rewritten from the JSONL on close)
    tb/              TensorBoard event files (when tensorboard is installed)
    checkpoint.pt    the latest checkpoint (agents.common.checkpoint)
    plots/           learning curves (agents.common.plots)

``RunDir.create`` refuses a folder that already holds a run unless ``resume=True``, in which case
the config must match (names the mismatched keys). ``RunDir.open`` and a resume read only folders of
:data:`RUN_FORMAT`; one of an older layout is brought up to date by ``AGENT migrate PATH``
(:mod:`agents.common.migrate`).
"""

from __future__ import annotations

import csv
import datetime as _dt
import io
import json
import math
import os
import subprocess
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

import compenv
from agents.common.checkpoint import migrate_hint
from agents.common.config import MISSING, config_diff
from compenv.io import OutputError, atomic_write_text, check_output

__all__ = ["ADAPT_FILES", "RUN_FORMAT", "MetricLogger", "RunDir", "RunDirError"]

#: The run-folder layout this version writes and reads (``run.json``'s ``"format"``; without one: 1).
RUN_FORMAT = 2

#: What ``wm3c adapt`` and ``mtsac adapt`` write into their --out folder, the first one first
#: (compenv.io.check_output: any other file there is refused without --force).
ADAPT_FILES = ("adaptation.json", "adaptation.md")


def _yaml_value(value: Any) -> str:
    """``value`` as it is written after ``--set KEY=`` (YAML: ``null``, ``1.0``, ``[a, b]``)."""
    return yaml.safe_dump(value, default_flow_style=True).strip().removesuffix("...").strip()


def _dotted(config: Mapping[str, Any], key: str) -> Any:
    """The value at a dotted key of a nested config dict (:data:`MISSING` where it has none)."""
    value: Any = config
    for part in key.split("."):
        if not isinstance(value, Mapping) or part not in value:
            return MISSING
        value = value[part]
    return value


class RunDirError(ValueError):
    """A run folder that cannot be created, opened or resumed as asked."""


def resume_mismatch(
    path: str | os.PathLike,
    mismatched: list[str],
    stored: Mapping[str, Any],
    config: Mapping[str, Any],
    *,
    agent: str | None = None,
) -> RunDirError:
    """The error for a resume whose config differs from the run's (nested dicts): each key with the
    run's value and the new one, and the ``--set`` options that give the run's own values back.

    Keys that the run's config lacks were added after the run was written: no ``--set`` gives such
    a run's value back, and the error names ``<agent> migrate``, which writes the run's config in
    the current layout (:mod:`agents.common.migrate`)."""

    def values(keys: list[str]) -> str:
        return "; ".join(f"{k}: the run's {_dotted(stored, k)!r}, now {_dotted(config, k)!r}" for k in keys)

    absent = [k for k in mismatched if _dotted(stored, k) is MISSING]
    if absent:
        others = [k for k in mismatched if k not in absent]
        differ = f"; other keys differ too: {', '.join(others)} ({values(others)})" if others else ""
        return RunDirError(
            f"cannot resume {str(path)!r}: its config predates the keys {', '.join(absent)} (an older layout); "
            f"{migrate_hint(agent or '<agent>', path)}, then resume{differ}"
        )
    sets = " ".join(f"--set {k}={_yaml_value(_dotted(stored, k))}" for k in mismatched)
    return RunDirError(
        f"cannot resume {str(path)!r} with another config; mismatched keys: {', '.join(mismatched)} "
        f"({values(mismatched)}). "
        f"Resume with the run's own values ({sets}) or choose another --out"
    )


class RunDir:
    """The files of one run. Use :meth:`create` (new or resumed run) or :meth:`open` (read one)."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)

    config_path = property(lambda self: self.path / "config.yaml")
    info_path = property(lambda self: self.path / "run.json")
    metrics_path = property(lambda self: self.path / "metrics.jsonl")
    csv_path = property(lambda self: self.path / "metrics.csv")
    tb_dir = property(lambda self: self.path / "tb")
    checkpoint_path = property(lambda self: self.path / "checkpoint.pt")
    plots_dir = property(lambda self: self.path / "plots")

    @classmethod
    def create(
        cls,
        path: str | os.PathLike,
        *,
        agent: str,
        config: Mapping[str, Any],
        resume: bool = False,
        ignore_keys: tuple[str, ...] = (),
        force: bool = False,
    ) -> RunDir:
        """A new run folder for ``agent`` (or, with ``resume``, the existing one of the same config).

        A new run goes into a new or empty folder: one that holds files of anything but a run is
        refused, naming them, unless ``force`` (:func:`compenv.io.check_output`)."""
        run = cls(path)
        try:
            check_output(run.path, marker=run.info_path.name, own=("*",), force=force)
        except OutputError as err:
            raise RunDirError(str(err)) from None
        exists = run.info_path.exists()
        if exists and not resume:
            raise RunDirError(
                f"{str(run.path)!r} already holds a run; pass --resume to continue it or choose another --out"
            )
        if resume and not exists:
            raise RunDirError(f"cannot resume: {str(run.path)!r} holds no run (no run.json)")
        if exists:
            info = run.info()
            run._check_format(info)
            if info.get("agent") != agent:
                raise RunDirError(f"{str(run.path)!r} is a run of agent {info.get('agent')!r}, not of {agent!r}")
            stored = run.config()
            mismatched = [k for k in config_diff(dict(config), stored) if k not in ignore_keys]
            if mismatched:
                raise resume_mismatch(run.path, mismatched, stored, config, agent=agent)
        run.path.mkdir(parents=True, exist_ok=True)
        info = {
            "format": RUN_FORMAT,
            "agent": agent,
            "created": run.info().get("created") if exists else _dt.datetime.now(_dt.timezone.utc).isoformat(),
            "command": sys.argv,
            "versions": _versions(),
            "code": code_version(),
        }
        # run.json last: a folder with it always has its config too
        atomic_write_text(run.config_path, yaml.safe_dump(dict(config), sort_keys=False))
        atomic_write_text(run.info_path, json.dumps(info, indent=2) + "\n")
        return run

    @classmethod
    def open(cls, path: str | os.PathLike, agent: str | None = None) -> RunDir:
        """An existing run folder (of ``agent``, when given)."""
        run = cls(path)
        if not run.info_path.exists():
            raise RunDirError(f"{str(run.path)!r} is not a run folder (no run.json)")
        info = run.info()
        found = info.get("agent")
        if agent is not None and found != agent:
            raise RunDirError(f"{str(run.path)!r} is a run of agent {found!r}, not of {agent!r}")
        run._check_format(info)
        return run

    def _check_format(self, info: Mapping[str, Any]) -> None:
        """A :class:`RunDirError` unless ``run.json`` (``info``) is of :data:`RUN_FORMAT`."""
        found = info.get("format", 1)
        if found == RUN_FORMAT:
            return
        if isinstance(found, int) and found < RUN_FORMAT:
            raise RunDirError(
                f"{str(self.path)!r} is a run folder of format {found}, an older layout than this version's "
                f"{RUN_FORMAT}: {migrate_hint(info.get('agent'), self.path)}"
            )
        raise RunDirError(f"{str(self.path)!r} has run format {found!r}; this version reads format {RUN_FORMAT}")

    def stamp(self, key: str, value: Any) -> None:
        """Set ``run.json``'s ``key`` to ``value`` (JSON), e.g. how a run was executed (compiled, threads)."""
        info = self.info()
        info[key] = value
        atomic_write_text(self.info_path, json.dumps(info, indent=2) + "\n")

    def info(self) -> dict[str, Any]:
        """``run.json`` as a dict (empty when missing)."""
        return json.loads(self.info_path.read_text()) if self.info_path.exists() else {}

    def config(self) -> dict[str, Any]:
        """``config.yaml`` as a dict."""
        return yaml.safe_load(self.config_path.read_text()) or {}

    def metrics(self) -> list[dict[str, Any]]:
        """Every row of ``metrics.jsonl`` (a torn last line, from a killed run, is skipped)."""
        if not self.metrics_path.exists():
            return []
        rows = []
        for line in self.metrics_path.read_text().splitlines():
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:
                continue
        return rows

    def __repr__(self) -> str:
        return f"RunDir({str(self.path)!r})"


def code_version() -> dict[str, Any]:
    """The git commit of the code that runs (and whether its tree had uncommitted edits), when the
    package is a git checkout; ``{}`` for an installed copy or without git."""
    root = Path(compenv.__file__).resolve().parent.parent
    if not (root / ".git").exists():
        return {}
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10)
        status = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True, text=True, timeout=10,
        )  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return {}
    if head.returncode != 0:
        return {}
    return {"commit": head.stdout.strip(), "dirty": bool(status.stdout.strip())}


def _versions() -> dict[str, str]:
    out = {"compenv": compenv.__version__, "python": sys.version.split()[0]}
    for name in ("torch", "stable_baselines3", "gymnasium", "numpy"):
        module = sys.modules.get(name)
        if module is not None:
            out[name] = getattr(module, "__version__", "?")
    return out


class MetricLogger:
    """Logs scalar rows to ``metrics.jsonl`` (appended, flushed), TensorBoard and, on close, CSV.

    ``log(step, {"loss/rep": 0.3, ...})``: keys are ``group/name``; non-finite values are kept in
    the JSONL as ``null`` so that a diverging run is visible rather than hidden.
    """

    def __init__(self, run: RunDir, tensorboard: bool = True, resume_step: int | None = None):
        self.run = run
        run.path.mkdir(parents=True, exist_ok=True)
        if resume_step is not None and run.metrics_path.exists():
            # a resumed run continues from its checkpoint: drop rows logged after it
            kept = [r for r in run.metrics() if r.get("step", 0) <= resume_step]
            atomic_write_text(run.metrics_path, "".join(json.dumps(r) + "\n" for r in kept))
        self._file = open(run.metrics_path, "a", encoding="utf-8")  # noqa: SIM115 - closed in close()
        self._writer = None
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter

                self._writer = SummaryWriter(str(run.tb_dir), purge_step=resume_step)
            except ImportError:  # tensorboard not installed: JSONL and CSV only
                self._writer = None

    def log(self, step: int, metrics: Mapping[str, Any]) -> None:
        """Write one row of scalar ``metrics`` at ``step``."""
        row: dict[str, Any] = {"step": int(step)}
        for key, value in metrics.items():
            number = float(value)
            row[key] = number if math.isfinite(number) else None
            if self._writer is not None:
                self._writer.add_scalar(key, number, int(step))
        self._file.write(json.dumps(row) + "\n")
        self._file.flush()

    def close(self) -> None:
        """Flush everything and write ``metrics.csv`` (columns: step, then every key seen)."""
        if self._file.closed:
            return
        self._file.close()
        if self._writer is not None:
            self._writer.close()
        rows = self.run.metrics()
        keys = ["step"] + sorted({k for r in rows for k in r} - {"step"})
        buffer = io.StringIO()
        writer = csv.DictWriter(buffer, fieldnames=keys, restval="")
        writer.writeheader()
        writer.writerows(rows)
        atomic_write_text(self.run.csv_path, buffer.getvalue())

    def __enter__(self) -> MetricLogger:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
