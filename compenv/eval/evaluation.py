"""The evaluation protocol's entry point, :func:`evaluate`.

Episodes are fixed by ``(split digest, task, episode index, seed)``: every agent sees the same
initial states, and a rerun gives the same numbers for a deterministic agent. Episodes of
different tasks run side by side, in one of two steppings (:data:`STEPPINGS`):

- ``"lockstep"``: the suite's vector env, one sub-environment per task, all stepped together
  (in this process with ``vectorization_mode="sync"``, in one worker process per task with
  ``"async"``); one agent copy per task acts in this process, or one batched agent for all.
- ``"episodes"``: each task's episodes run whole, one task after another, in a pool of worker
  processes (``"async"``; in this process with ``"sync"``), each with its own copy of the agent, so
  no step waits for another task's. Every task gets a copy of the agent as given and plays its
  episodes in order, as in lockstep, so the records are the same to the last digit.

The adaptation protocol is :mod:`compenv.eval.adaptation`'s; the loop itself is
:mod:`compenv.eval.loop`, the worker pool :mod:`compenv.eval.workers`, the stamp
:mod:`compenv.eval.stamp`. An agent declares it can be copied into workers by a ``clone()``
method (a copy that acts as the original would from here on), and it must pickle (the copy
travels to the worker by pickle).
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
from collections.abc import Callable, Sequence
from typing import Any

from tqdm import tqdm

from compenv._checks import bool_value, int_at_least
from compenv.envs.vector import refuse_unguarded_main
from compenv.eval.adapters import as_agent
from compenv.eval.agent_api import (
    acts_batched,
    check_spaces,
    copyable,
    describe,
    is_privileged,
    run_id,
)
from compenv.eval.identity import agent_fingerprint
from compenv.eval.loop import AgentActionError, EpisodePlan, episode_seed, run_chunk, video_path
from compenv.eval.record_file import EpisodeLog, EvaluationInterrupted, Terminated, signals_as_interrupts
from compenv.eval.report import EpisodeRecord, Report, jsonable
from compenv.eval.stamp import PRIVILEGED_INFO, family_env_kwargs, make_stamp, resolved_env_kwargs
from compenv.eval.workers import (
    STEPPINGS,
    check_modes,
    resolve_stepping,
    run_in_workers,
    stepping_and_blob,
    usable_cpus,
)
from compenv.registration import make
from compenv.tasks.catalog import TaskSpec, get_task
from compenv.tasks.splits import Split, load_split

__all__ = [
    "EVAL_PHASES",
    "STEPPINGS",
    "AgentActionError",
    "EvaluationInterrupted",
    "acts_batched",
    "copyable",
    "episode_seed",
    "evaluate",
    "resolve_stepping",
    "run_episodes",
]

EVAL_PHASES = ("train", "test", "all")


def run_episodes(
    agent: Any,
    tasks: Sequence[str | TaskSpec],
    episodes: int,
    seed: int,
    digest: str,
    *,
    vectorization_mode: str = "sync",
    num_envs: int | None = None,
    progress: bool | tqdm = True,
    batched: bool = True,
    run: str | None = None,
    privileged: bool = False,
    stepping: str = "lockstep",
    skip: frozenset[tuple[str, int]] = frozenset(),
    on_episode: Callable[[EpisodeRecord], None] | None = None,
    video: int = 0,
    video_dir: str | os.PathLike | None = None,
    **env_kwargs: Any,
) -> list[EpisodeRecord]:
    """Run ``episodes`` episodes of every task, ``num_envs`` tasks side by side (default: all).

    The ``(task, episode)`` pairs in ``skip`` are not run (nor returned); ``on_episode`` is handed
    each record (its ``run`` set) as its episode ends.

    With ``batched`` (the default) an agent with ``start_batch`` and ``act_batch`` acts for all the
    tasks side by side in one call per step (:func:`acts_batched`); otherwise each task's own copy
    of the agent is asked with ``act``. The agent reads the true state (``PRIVILEGED_INFO``) only
    if ``privileged``. ``stepping`` is one of :data:`STEPPINGS` (:func:`resolve_stepping`); with
    ``"episodes"``, ``num_envs`` is the number of worker processes (default: one per CPU, at most
    one per task) and every agent acts with ``act``. The first ``video`` episodes of each task are
    recorded as mp4 files in ``video_dir`` (:func:`~compenv.eval.loop.video_path`).
    """
    specs = [get_task(t) for t in tasks]
    if len({s.family for s in specs}) > 1:
        raise ValueError(f"tasks of one family at a time, got {sorted({s.family for s in specs})}")
    if num_envs is not None:
        num_envs = int_at_least("num_envs", num_envs, 1)
    stepping, blob = stepping_and_blob(agent, vectorization_mode, stepping, batched)
    kwargs = family_env_kwargs(specs[0].family, env_kwargs, privileged) if specs else {}
    hide = () if privileged or not specs else PRIVILEGED_INFO.get(specs[0].family, ())
    skip = frozenset((t, e) for t, e in skip if e < episodes and t in {s.name for s in specs})
    order = {s.name: i for i, s in enumerate(specs)}
    specs = [s for s in specs if any((s.name, e) not in skip for e in range(episodes))]  # those with work left
    own_bar = not isinstance(progress, tqdm)
    total = len(specs) * episodes - sum(1 for t, _ in skip if t in {s.name for s in specs})
    bar = tqdm(total=total, desc="episodes", unit="ep", disable=not progress) if own_bar else progress
    records: list[EpisodeRecord] = []
    folder = None if video_dir is None else os.fspath(video_dir)
    plan = EpisodePlan(episodes, seed, digest, kwargs, vectorization_mode, batched, tuple(hide), skip, video, folder)
    whole = dataclasses.replace(plan, mode="sync", batched=False)  # one task at a time, acting with act

    def tell(record: EpisodeRecord) -> None:
        if on_episode is not None:
            on_episode(record if run is None else dataclasses.replace(record, run=run))

    try:
        if stepping == "episodes" and vectorization_mode == "async" and specs:
            workers = min(len(specs), num_envs or usable_cpus())
            records = run_in_workers(blob, specs, whole, bar, workers, tell)
        elif stepping == "episodes":
            for spec in specs:
                records += run_chunk(agent, [spec], whole, bar, tell)
        else:
            size = num_envs or len(specs) or 1
            for start in range(0, len(specs), size):
                records += run_chunk(agent, specs[start : start + size], plan, bar, tell)
    finally:
        if own_bar:
            bar.close()
    if run is not None:
        records = [dataclasses.replace(r, run=run) for r in records]
    return sorted(records, key=lambda r: (order[r.task], r.episode))


def check_env_kwargs(
    spec: TaskSpec, env_kwargs: dict[str, Any], agent: Any = None, resolved: dict | None = None
) -> None:
    """Build one env of ``spec`` with ``env_kwargs`` (nothing rendered), so that a bad setting fails here,
    before any worker process or progress bar starts; an ``agent`` that checks spaces (a trained model's)
    is shown the env's (:func:`~compenv.eval.agent_api.check_spaces`)."""
    env = make(spec.name, **env_kwargs)
    try:
        if agent is not None:
            check_spaces(agent, env.observation_space, env.action_space, resolved or env_kwargs)
    finally:
        env.close()


def phase_tasks(split: Split, phase: str, only: Sequence[str] | None = None) -> list[TaskSpec]:
    """The tasks of ``phase`` (``"train"``, ``"test"`` or ``"all"``), or just those named in ``only``."""
    if phase not in EVAL_PHASES:
        raise ValueError(f"unknown phase {phase!r}; allowed: {', '.join(EVAL_PHASES)}")
    specs = split.tasks(None if phase == "all" else phase)
    if only is None:
        return specs
    if isinstance(only, (str, TaskSpec)):
        name = only if isinstance(only, str) else only.name
        raise TypeError(f"tasks must be a list of task names, got the single {name!r}: give tasks=[{name!r}]")
    names = [get_task(t).name for t in only]
    if not names:
        raise ValueError(f"tasks is empty: name at least one {phase} task of split {split.name!r}, or None for all")
    missing = [n for n in names if n not in {s.name for s in specs}]
    if missing:
        raise ValueError(
            f"not {phase} tasks of split {split.name!r}: {missing}; its {phase} tasks: {[s.name for s in specs]}"
        )
    return [s for s in specs if s.name in set(names)]


def split_info(split: Split, specs: Sequence[TaskSpec]) -> dict[str, Any]:
    return {
        "name": split.name,
        "digest": split.digest,
        "family": split.family,
        "kinds": {s.name: split.kind(s.name) for s in specs},
        "tokens": {s.name: dict(s.tokens) for s in specs},
    }


def evaluate(
    agent: Any,
    split: str | os.PathLike | Split = "wm3c",
    phase: str = "test",
    episodes: int = 10,
    seed: int = 0,
    *,
    vectorization_mode: str = "sync",
    num_envs: int | None = None,
    tasks: Sequence[str] | None = None,
    progress: bool = True,
    batched: bool = True,
    run: str | None = None,
    stepping: str = "auto",
    record: str | os.PathLike | None = None,
    resume: bool = False,
    replace_record: bool = False,
    agent_args: dict[str, Any] | None = None,
    name: str | None = None,
    video: int = 0,
    video_dir: str | os.PathLike | None = None,
    **env_kwargs: Any,
) -> Report:
    """Evaluate ``agent`` on the ``phase`` tasks (``"train"``, ``"test"`` or ``"all"``) of ``split``.

    ``agent``: an object with ``act(obs, info)`` (and optionally ``reset(task)``), a callable, a
    Stable-Baselines3 model, ``"random"``, ``"expert"``, ``"planner"`` (CompSynth), ``"PLUGIN:ARG"`` or
    ``"MODULE:FACTORY"``. ``env_kwargs`` go to every environment (e.g. ``obs_mode="state"``) and are
    recorded in the report's stamp. CompMW episodes are scored by success, CompSynth's by return
    (:func:`scored_by`).
    ``num_envs`` tasks run side by side (default: all of them); ``tasks`` restricts the evaluation
    to some tasks of the phase. An agent with ``start_batch``/``act_batch`` acts for the tasks side
    by side in one call per step unless ``batched=False`` (:func:`acts_batched`).

    ``stepping`` (:data:`STEPPINGS`, :func:`resolve_stepping`): with ``vectorization_mode="async"``
    and the default ``"auto"``, an agent that can be copied (a ``clone()`` method, picklable: the
    reference agents) and does not act batched runs whole episodes in ``num_envs`` worker
    processes (default: one per CPU), each with its own copy, instead of stepping every task in
    lockstep; the records are the same either way. The stamp says which stepping ran.

    ``run`` names the training run the agent comes from (default: the agent's ``run_id``, if it
    has one), apart from ``seed``, which fixes the episodes: every run of every agent meets the
    same episodes by default, and reports of several runs merge into one, paired per episode,
    with run-level confidence intervals.

    Only a privileged agent (``agent.privileged``: the scripted expert, the CompSynth planner), or
    any agent with ``privileged=True``, gets the true state in its info (``PRIVILEGED_INFO``); the
    stamp says which, and privileged results never merge with unprivileged ones.

    ``record``: a JSON-lines file (:mod:`compenv.eval.record_file`) each finished episode is
    appended to as it ends. Ctrl-C or SIGTERM then ends the evaluation with
    :class:`~compenv.eval.record_file.EvaluationInterrupted` (a ``KeyboardInterrupt``) saying what
    was kept, and ``resume=True`` runs only the episodes the file lacks: the report equals an
    uninterrupted run's for an agent whose episodes do not depend on the ones before (an agent
    drawing from one random stream across episodes, as ``"random"`` does, plays the resumed
    episodes with other draws). An existing file is never overwritten without ``resume``, unless
    ``replace_record``: then it is replaced once the arguments have been checked, as the
    evaluation starts. SIGTERM is turned into that clean end only while a record is kept.

    ``agent_args`` go to a class or factory (``"MODULE:NAME"``, ``"FILE.py:NAME"``, or a class given
    as is). ``name`` names the agent in the report (``stamp["agent_name"]``; default: its
    ``describe()``, ``name`` or class); ``stamp["agent_fingerprint"]`` is the digest of what was
    evaluated (:mod:`compenv.eval.identity`). Reports of different names or fingerprints never merge.

    ``video``: the first ``video`` episodes of each task are recorded from the envs' camera as
    ``video_dir/TASK-EPISODE.mp4`` (CompMW only, whatever ``obs_mode``); ``report.videos`` lists them.
    """
    episodes = int_at_least("episodes", episodes, 1)
    seed = int_at_least("seed", seed, 0)
    if num_envs is not None:
        int_at_least("num_envs", num_envs, 1)
    check_modes(vectorization_mode, stepping)
    if vectorization_mode == "async":
        refuse_unguarded_main()  # a spawned worker re-running an unguarded main stops before any work
    sp = load_split(split)
    specs = phase_tasks(sp, phase, tasks)
    resolved = resolved_env_kwargs(env_kwargs, sp.family)
    asked_privileged = bool_value("privileged", env_kwargs.pop("privileged", False))  # before the agent loads
    video = int_at_least("video", video, 0)
    if video and sp.family != "metaworld":
        raise ValueError(
            f"video={video}: split {sp.name!r} is of family {sp.family!r}, which has no camera; "
            "videos are of CompMW tasks"
        )
    if video and video_dir is None:
        raise ValueError(f"video={video} needs video_dir, the folder the videos are written to")
    if video and not (resume or replace_record):
        taken = [
            str(p)
            for t in specs
            for e in range(min(video, episodes))
            if (p := video_path(video_dir, t.name, e)).exists()
        ]
        if taken:
            raise FileExistsError(
                f"video files exist already ({', '.join(taken[:3])}{' ...' if len(taken) > 3 else ''}): give another "
                "video_dir, resume=True (keeping them) or replace_record=True (replacing them)"
            )
    if name is not None and (not isinstance(name, str) or not name.strip()):
        raise ValueError(f"name must be a non-empty string, got {name!r}")
    given = agent
    agent = as_agent(agent, seed=seed, env_kwargs=resolved, agent_args=agent_args)
    privileged = is_privileged(agent) or asked_privileged
    check_env_kwargs(specs[0], family_env_kwargs(sp.family, env_kwargs, privileged), agent, resolved)
    fingerprint = agent_fingerprint(given, agent, agent_args)
    run = run_id(agent) if run is None else str(run)
    stepping = resolve_stepping(agent, vectorization_mode, stepping, batched)
    if stepping == "episodes" and vectorization_mode == "async":
        side_by_side = min(len(specs), num_envs or usable_cpus())
    else:
        side_by_side = len(specs) if num_envs is None else num_envs
    stamp = make_stamp(
        sp,
        resolved,
        agent,
        privileged,
        phases=["train", "test"] if phase == "all" else [phase],
        seeds=[seed],
        episodes_per_task=episodes,
        vectorization_mode=vectorization_mode,
        stepping=stepping,
        num_envs=side_by_side,
        batched_acting=stepping == "lockstep" and batched and acts_batched(agent),
        runs=[] if run is None else [run],
        agent_name=name.strip() if name is not None else describe(agent),
        agent_fingerprint=fingerprint,
    )
    header = {
        "split": sp.name,
        "digest": sp.digest,
        "agent": stamp["agent"],
        "agent_name": stamp["agent_name"],
        "agent_fingerprint": fingerprint,
        "privileged": privileged,
        "env_kwargs": resolved,
        "seed": seed,
        "run": run,
        "tasks": [s.name for s in specs],
        "episodes": episodes,
    }
    if record is not None and replace_record and not resume and os.path.isfile(record):
        os.remove(record)  # asked for, and only now that the evaluation has been checked
    log = EpisodeLog(record, jsonable(header), resume) if record is not None else None
    kept = list(log.records) if log is not None else []
    finished: list[EpisodeRecord] = []

    def ended(rec: EpisodeRecord) -> None:
        finished.append(rec)
        if log is not None:
            log.append(rec)

    try:
        with signals_as_interrupts() if log is not None else contextlib.nullcontext():
            records = run_episodes(
                agent,
                specs,
                episodes,
                seed,
                sp.digest,
                vectorization_mode=vectorization_mode,
                num_envs=num_envs,
                progress=progress,
                batched=batched,
                run=run,
                privileged=privileged,
                stepping=stepping,
                skip=frozenset(log.done()) if log is not None else frozenset(),
                on_episode=ended,
                video=video,
                video_dir=video_dir,
                **env_kwargs,
            )
    except KeyboardInterrupt as err:
        name = "SIGTERM" if isinstance(err, Terminated) else "SIGINT"
        path = log.path if log is not None else None
        raise EvaluationInterrupted(
            name, len(kept) * (log is not None) + len(finished), len(specs) * episodes, path
        ) from None
    finally:
        if log is not None:
            log.close()
    if kept:
        stamp["resumed"] = True
        wanted = {s.name for s in specs}
        order = {s.name: i for i, s in enumerate(specs)}
        records = sorted(
            [r for r in kept if r.task in wanted and r.episode < episodes] + records,
            key=lambda r: (order[r.task], r.episode),
        )
    videos = {}
    if video:
        for spec in specs:
            paths = [video_path(video_dir, spec.name, e) for e in range(min(video, episodes))]
            if any(p.is_file() for p in paths):
                videos[spec.name] = [str(p) for p in paths if p.is_file()]
    return Report(split=split_info(sp, specs), episodes=records, stamp=stamp, videos=videos)
