"""One job of an experiment: a training run of an (agent, seed) or an adaptation of it to one test task.

A job is one process of the agent's own command line. Its folder, ``DIR/jobs/<train|adapt>/<label>-<digest>``,
is keyed by a digest of everything that makes its result (agent kind, preset, overrides, seed, split
and its digest, tasks, budgets, env settings; an adaptation's includes its training job's digest)::

    job.json          the job: its resolved config, digest, command line
    attempt-N.json    each attempt: command, resumed or not, worker and agent process ids, priority, exit status
    attempt-N.log     the agent's output of that attempt
    run/              the agent's run folder (training) or adaptation folder (adaptation)
    DONE.json         written last, atomically: the job is done (a rerun skips it)

An attempt of a training job whose folder holds a checkpoint passes ``--resume``: a job that died
(its worker or its process killed, the machine stopped) continues from its last checkpoint. A run
folder without a checkpoint, or a half-written adaptation, is started again.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from compenv.experiment.drivers import DRIVERS
from compenv.experiment.schema import Experiment
from compenv.io import atomic_write_text

DONE = "DONE.json"
#: environment of every job: one thread per library (a job's CPUs are given by Ray, not by BLAS)
THREAD_ENV = {
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "NUMEXPR_NUM_THREADS": "1",
    "PYTHONUNBUFFERED": "1",
}


class JobFailed(RuntimeError):
    """A job's process exited with an error (Ray retries it, up to the experiment's ``retries``)."""


@dataclass
class Job:
    """What a job runs and where: enough to run it on any worker that sees ``folder``."""

    kind: str  # "train" or "adapt"
    agent: str  # the agent's name in the experiment
    seed: int
    digest: str
    folder: str
    argv: list[str]  # after the Python interpreter: ["-m", "agents.wm3c.cli", ...]
    config: dict[str, Any]
    task: str | None = None
    depends: str | None = None  # the training job's digest (adaptations)
    cpus: float = 1.0
    gpus: float = 0.0
    resumable: bool = False
    expects: list[str] = field(default_factory=list)  # files under run/ that a finished job has

    @property
    def name(self) -> str:
        return Path(self.folder).name

    @property
    def run_dir(self) -> Path:
        return Path(self.folder) / "run"

    def done(self) -> bool:
        return (Path(self.folder) / DONE).exists()

    def attempts(self) -> list[dict[str, Any]]:
        out = []
        for path in sorted(Path(self.folder).glob("attempt-*.json"), key=lambda p: int(p.stem.split("-")[1])):
            try:
                out.append(json.loads(path.read_text()))
            except (OSError, json.JSONDecodeError):
                continue
        return out


def digest(config: dict[str, Any]) -> str:
    """The first 12 hex digits of the SHA-256 of ``config`` as canonical JSON."""
    text = json.dumps(config, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def _folder(root: Path, group: str, label: str, key: str) -> Path:
    """``root/jobs/group/label-key``; an existing folder of the same digest under another label is reused."""
    base = root / "jobs" / group
    found = sorted(base.glob(f"*-{key}")) if base.is_dir() else []
    return found[0] if found else base / f"{label}-{key}"


def plan(exp: Experiment, out: str | os.PathLike) -> list[Job]:
    """Every job of the experiment: each (agent, seed) training, then each (agent, seed, test task) adaptation."""
    root = Path(out).resolve()
    jobs: list[Job] = []
    split = {"name": exp.split.name, "digest": exp.split.digest}
    for name, agent in exp.agents.items():
        driver = DRIVERS[agent.kind]
        for seed in exp.seeds:
            config = {
                "job": "train",
                "kind": agent.kind,
                "preset": agent.preset,
                "preset_values": driver.preset_chain(agent.preset),
                "overrides": driver.train_overrides(exp, agent, seed),
                "seed": seed,
                "split": split,
                "train_tasks": exp.train_tasks,
                "test_tasks": exp.test_tasks,
                "steps": exp.train["steps"],
                "env": exp.env,
                "device": agent.device,
            }
            if agent.compile != "auto":  # only when set: the digests of files without it stay as they were
                config["compile"] = agent.compile
            key = digest(config)
            folder = _folder(root, "train", f"{name}-s{seed}", key)
            train = Job(
                kind="train",
                agent=name,
                seed=seed,
                digest=key,
                folder=str(folder),
                argv=driver.train_argv(exp, agent, seed, str(folder / "run")),
                config=config,
                cpus=agent.train_resources.cpus,
                gpus=agent.train_resources.gpus,
                resumable=True,
                expects=["checkpoint.pt"],
            )
            jobs.append(train)
            if exp.adapt is None:
                continue
            for task in exp.tested_tasks:
                aconfig = {
                    "job": "adapt",
                    "train": key,
                    "task": task,
                    "mode": agent.adapt,
                    "budgets": exp.adapt["budgets"],
                    "episodes": exp.adapt["episodes"],
                    "eval_seed": exp.adapt["eval_seed"],
                    "device": agent.device,
                }
                akey = digest(aconfig)
                afolder = _folder(root, "adapt", f"{name}-s{seed}-{task}", akey)
                jobs.append(
                    Job(
                        kind="adapt",
                        agent=name,
                        seed=seed,
                        digest=akey,
                        folder=str(afolder),
                        argv=driver.adapt_argv(exp, agent, str(folder / "run"), task, str(afolder / "run")),
                        config=aconfig,
                        task=task,
                        depends=key,
                        cpus=agent.adapt_resources.cpus,
                        gpus=agent.adapt_resources.gpus,
                        expects=["adaptation.json"],
                    )
                )
    return jobs


# ---------------------------------------------------------------------------------- running one job
#: runs the agent's command after asking Linux to kill it when its parent (the worker) dies, so that
#: a retried job never runs beside a survivor of its killed attempt (the request survives exec)
_LAUNCHER = (
    "import ctypes, os, signal, sys\n"
    "try:\n"
    "    ctypes.CDLL('libc.so.6', use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG\n"
    "except (OSError, AttributeError):\n"
    "    pass\n"
    "if os.getppid() != int(sys.argv[1]):\n"
    "    sys.exit('the worker that started this job is gone')\n"
    "os.execv(sys.executable, [sys.executable, *sys.argv[2:]])\n"
)


def _alive(pid: int | None) -> bool:
    if not pid:
        return False
    try:
        os.kill(pid, 0)
    except (ProcessLookupError, PermissionError):
        return False
    try:  # a zombie is not running
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        return state != "Z"
    except OSError:
        return True


def _stop_leftover(attempts: list[dict[str, Any]]) -> None:
    """Kill a previous attempt's agent process that is still running (same host only)."""
    for a in attempts:
        pid = a.get("pid")
        if a.get("host") == socket.gethostname() and a.get("rc") is None and _alive(pid):
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                continue
            for _ in range(100):
                if not _alive(pid):
                    break
                time.sleep(0.05)


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def run_job(job_dict: dict[str, Any], *_after: Any) -> dict[str, Any]:
    """Run one job to its end in this process (a Ray task calls this); returns its ``DONE.json`` content.

    ``_after``: the results of the jobs this one waits for (Ray hands them in once they are done).
    Raises :class:`JobFailed` when the agent's process fails: Ray retries the task, and the retry
    resumes from the checkpoint.
    """
    job = Job(**job_dict)
    folder = Path(job.folder)
    done = folder / DONE
    if done.exists():
        return json.loads(done.read_text())
    folder.mkdir(parents=True, exist_ok=True)
    atomic_write_text(folder / "job.json", json.dumps(asdict(job), indent=1) + "\n")
    previous = job.attempts()
    _stop_leftover(previous)
    number = len(previous) + 1
    resume = job.resumable and (job.run_dir / "checkpoint.pt").exists()
    if not resume and job.run_dir.exists():
        shutil.rmtree(job.run_dir)  # no checkpoint to continue from: start again
    argv = [sys.executable, *job.argv, *(["--resume"] if resume else [])]
    record: dict[str, Any] = {
        "attempt": number,
        "resume": resume,
        "argv": argv,
        "host": socket.gethostname(),
        "worker_pid": os.getpid(),
        "niceness": os.nice(0),  # the worker's priority, which the agent process inherits
        "pid": None,
        "started": _now(),
        "rc": None,
    }
    path = folder / f"attempt-{number}.json"
    atomic_write_text(path, json.dumps(record, indent=1) + "\n")
    env = {**os.environ, **THREAD_ENV}
    t0 = time.perf_counter()
    with open(folder / f"attempt-{number}.log", "wb") as log:
        launcher = [sys.executable, "-c", _LAUNCHER, str(os.getpid()), *argv[1:]]
        proc = subprocess.Popen(launcher, stdout=log, stderr=subprocess.STDOUT, env=env)
        record["pid"] = proc.pid
        atomic_write_text(path, json.dumps(record, indent=1) + "\n")
        rc = proc.wait()
    record.update(rc=rc, finished=_now(), seconds=round(time.perf_counter() - t0, 3))
    atomic_write_text(path, json.dumps(record, indent=1) + "\n")
    missing = [f for f in job.expects if not (job.run_dir / f).exists()]
    if rc != 0 or missing:
        tail = (folder / f"attempt-{number}.log").read_text(errors="replace").strip().splitlines()[-5:]
        why = f"exit status {rc}" if rc != 0 else f"no {', '.join(missing)} in {job.run_dir}"
        raise JobFailed(f"job {job.name} attempt {number}: {why}; last lines of its log:\n  " + "\n  ".join(tail))
    result = {
        "job": job.name,
        "kind": job.kind,
        "agent": job.agent,
        "seed": job.seed,
        "task": job.task,
        "digest": job.digest,
        "attempts": number,
        "resumed": resume,
        "seconds": record["seconds"],
        "finished": record["finished"],
    }
    atomic_write_text(done, json.dumps(result, indent=1) + "\n")
    return result
