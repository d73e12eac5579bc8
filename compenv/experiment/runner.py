"""The fan-out: every job of an experiment as a Ray task with its declared resources, then the outputs.

Training jobs go first; each adaptation is handed its training job's result (a Ray object ref), so
Ray starts it only once that training run is done. A task whose job fails (its agent process
exits with an error, or its worker dies) is retried up to ``retries`` times, and the retry resumes
from the checkpoint (:mod:`compenv.experiment.jobs`). Jobs already done are not submitted at all:
a rerun of a finished experiment starts no job and no Ray; one that was interrupted does the rest.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

import yaml

from compenv.experiment.jobs import Job, plan, run_job
from compenv.experiment.schema import Experiment
from compenv.io import atomic_write_text

RAY_INSTALL = "pip install 'ray>=2.40'  (or: pip install -e '.[experiments]')"


def import_ray() -> Any:
    """Ray, or a clear error naming the install command."""
    try:
        import ray
    except ImportError:
        raise RuntimeError(f"compenv experiment runs its jobs on Ray, which is not installed: {RAY_INSTALL}") from None
    return ray


def _log(message: str) -> None:
    stamp = _dt.datetime.now().strftime("%H:%M:%S")
    print(f"[{stamp}] {message}", flush=True)


def start_ray(address: str | None, num_cpus: float | None, num_gpus: float | None) -> tuple[Any, bool]:
    """Join the cluster at ``address``, or start a local Ray with ``num_cpus`` (default: all) and no dashboard.

    Returns ``(ray, started_here)``; a Ray already initialized in this process is used as it is.
    """
    ray = import_ray()
    if ray.is_initialized():
        return ray, False
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    quiet = {"logging_level": "ERROR", "log_to_driver": False}
    if address:
        ray.init(address=address, **quiet)
    else:
        # Ray lowers its task workers' priority by 15 (its worker_niceness), so that on a machine doing
        # other work an experiment's jobs would get the cores last; they are the work here, so they run
        # at this process's priority unless RAY_worker_niceness says otherwise
        os.environ.setdefault("RAY_worker_niceness", "0")
        cpus = num_cpus if num_cpus is not None else os.cpu_count()
        ray.init(num_cpus=cpus, num_gpus=num_gpus, include_dashboard=False, **quiet)
    return ray, True


def _check_fits(ray: Any, jobs: list[Job], local: bool) -> None:
    have = ray.cluster_resources()
    for job in jobs:
        need = {"CPU": job.cpus, "GPU": job.gpus}
        short = {k: v for k, v in need.items() if v > have.get(k, 0.0)}
        if short:
            text = (
                f"job {job.name} asks for {', '.join(f'{v:g} {k}' for k, v in short.items())}, but the Ray cluster has "
                + ", ".join(f"{have.get(k, 0.0):g} {k}" for k in short)
            )
            if local:
                raise RuntimeError(text + " (lower its resources in the experiment file, or give --cpus / --gpus)")
            _log("warning: " + text + " (it waits for an autoscaler to add them)")


def _write_if_changed(path: Path, text: str) -> None:
    """Write ``path`` unless it holds ``text`` already (a rerun that does no work writes nothing)."""
    if not path.exists() or path.read_text() != text:
        atomic_write_text(path, text)


def run_experiment(
    exp: Experiment,
    out: str | os.PathLike,
    *,
    address: str | None = None,
    num_cpus: float | None = None,
    num_gpus: float | None = None,
    outputs: bool = True,
    log: Callable[[str], None] = _log,
) -> dict[str, Any]:
    """Run every job of ``exp`` not yet done (results in ``out``), then write the outputs.

    Returns ``{"jobs", "skipped", "ran", "failed": [names], "outputs": {name: path} or None}``.
    """
    root = Path(out).resolve()
    root.mkdir(parents=True, exist_ok=True)
    jobs = plan(exp, root)
    _write_if_changed(root / "experiment.yaml", yaml.safe_dump(exp.raw, sort_keys=False))
    _write_if_changed(root / "plan.json", json.dumps([asdict(j) for j in jobs], indent=1) + "\n")
    for warning in exp.warnings:
        log(f"warning: {warning}")
    todo = [j for j in jobs if not j.done()]
    skipped = [j for j in jobs if j.done()]
    for job in skipped:
        log(f"{job.kind} {job.name}: skipped (done)")
    log(
        f"experiment {exp.name!r}: {len(jobs)} jobs ({sum(j.kind == 'train' for j in jobs)} training, "
        f"{sum(j.kind == 'adapt' for j in jobs)} adaptation), {len(skipped)} done, {len(todo)} to run"
    )
    failed: list[str] = []
    if todo:
        try:
            failed = _run_on_ray(exp, todo, address, num_cpus, num_gpus, log)
        except KeyboardInterrupt:
            log(f"interrupted: the running jobs were stopped; run the same command again to resume ({root})")
            raise
    result: dict[str, Any] = {
        "jobs": len(jobs),
        "skipped": len(skipped),
        "ran": len(todo) - len(failed),
        "failed": failed,
        "outputs": None,
    }
    if failed:
        log(f"{len(failed)} job(s) failed: {', '.join(failed)}; their logs are in {root / 'jobs'}; rerun to retry them")
    elif outputs:
        from compenv.experiment.outputs import write_outputs

        result["outputs"] = write_outputs(exp, jobs, root, log=log)
    return result


def submission_order(exp: Experiment, jobs: list[Job]) -> list[Job]:
    """The order in which jobs go to Ray: every training before any adaptation, and the trainings seed by
    seed (each agent's run of the first seed, in the file's agent order, then of the second, ...), so
    that on fewer CPUs than jobs the agents' runs of one seed finish near each other and the results
    pair up as they come. An adaptation reaches Ray's queue only once its training is done."""
    return sorted(jobs, key=lambda j: (j.kind != "train", exp.seeds.index(j.seed)))


def _run_on_ray(
    exp: Experiment,
    todo: list[Job],
    address: str | None,
    num_cpus: float | None,
    num_gpus: float | None,
    log: Callable[[str], None],
) -> list[str]:
    ray, started_here = start_ray(address, num_cpus, num_gpus)
    try:
        _check_fits(ray, todo, local=address is None and started_here)
        task = ray.remote(run_job)
        refs: dict[str, Any] = {}
        by_ref: dict[Any, Job] = {}
        for job in submission_order(exp, todo):
            after = [refs[job.depends]] if job.depends in refs else []
            ref = task.options(
                num_cpus=job.cpus,
                num_gpus=job.gpus,
                max_retries=exp.retries,
                retry_exceptions=True,
                name=job.name,
            ).remote(asdict(job), *after)
            refs[job.digest] = ref
            by_ref[ref] = job
        seen = {j.digest: len(j.attempts()) for j in todo}
        pending, failed, finished = list(by_ref), [], 0
        while pending:
            ready, pending = ray.wait(pending, num_returns=1, timeout=1.0)
            for job in todo:  # new attempts: started, or retried (resuming from the checkpoint)
                attempts = job.attempts()
                for a in attempts[seen[job.digest] :]:
                    if a["attempt"] == 1:
                        what = "started"
                    else:
                        what = "retried" + (" (resuming from its checkpoint)" if a["resume"] else " (from the start)")
                    log(f"{job.kind} {job.name}: {what}, attempt {a['attempt']}")
                seen[job.digest] = len(attempts)
            for ref in ready:
                job = by_ref[ref]
                try:
                    done = ray.get(ref)
                except Exception as err:  # noqa: BLE001 - a failed job is reported, the others go on
                    failed.append(job.name)
                    train = next((j for j in todo if j.digest == job.depends), None)
                    if train is not None and train.name in failed:
                        log(f"{job.kind} {job.name}: not run: its training job {train.name} failed")
                        continue
                    lines = str(err).strip().splitlines()
                    # the JobFailed message and its log's last lines (a Ray error holds the traceback first)
                    at = next((i for i, ln in enumerate(lines) if "JobFailed: " in ln), None)
                    if at is None:
                        why = lines[-1] if lines else type(err).__name__
                    else:
                        why = " | ".join(
                            [lines[at].split("JobFailed: ", 1)[1], *(ln.strip() for ln in lines[at + 1 :])]
                        )
                    log(f"{job.kind} {job.name}: FAILED: {why.strip()}")
                    continue
                finished += 1
                log(
                    f"{job.kind} {job.name}: finished in {done['seconds']:.1f} s"
                    + (f" after {done['attempts']} attempts" if done["attempts"] > 1 else "")
                    + f" ({finished}/{len(todo)})"
                )
        return failed
    finally:
        if started_here:
            ray.shutdown()
