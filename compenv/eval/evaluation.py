"""The evaluation protocol: one loop that every agent is measured through.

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

An agent declares it can be copied into workers by a ``clone()`` method (a copy that acts as the
original would from here on), and it must pickle (the copy travels to the worker by pickle).
"""

from __future__ import annotations

import copy
import dataclasses
import datetime as dt
import hashlib
import inspect
import multiprocessing
import os
import pickle
import signal
import traceback
from collections import deque
from collections.abc import Sequence
from importlib import metadata
from multiprocessing.connection import wait as wait_for
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm import tqdm

from compenv._checks import int_at_least
from compenv.envs.vector import (
    UNGUARDED_MAIN_EXIT,
    VECTORIZATION_MODES,
    UnguardedMainError,
    make_task_vec,
    refuse_unguarded_main,
    spawning_workers,
)
from compenv.eval.adapters import as_agent, describe, per_env_copies, start_episode
from compenv.eval.report import AdaptationReport, EpisodeRecord, Report, curve_point
from compenv.registration import ENTRY_POINTS, make
from compenv.tasks.catalog import TaskSpec, get_task
from compenv.tasks.splits import Split, load_split

EVAL_PHASES = ("train", "test", "all")
#: How the episodes of tasks side by side are stepped (module docstring): ``"auto"`` picks
#: ``"episodes"`` with ``vectorization_mode="async"`` for an agent that can be copied (``clone()``,
#: picklable) and does not act batched, else ``"lockstep"``.
STEPPINGS = ("auto", "lockstep", "episodes")


class AgentActionError(RuntimeError):
    """An agent returned an action the environment cannot take."""


def episode_seed(digest: str, task: str, episode: int, seed: int) -> int:
    """The reset seed of one episode, a function of the split's content, the task, the index and the seed."""
    blob = f"{digest}|{task}|{episode}|{seed}".encode()
    return int.from_bytes(hashlib.sha256(blob).digest()[:4], "little") & 0x7FFFFFFF


def env_class(family: str) -> type:
    """The environment class a family's ids are registered with."""
    import importlib

    module, _, name = ENTRY_POINTS[family].partition(":")
    return getattr(importlib.import_module(module), name)


_NOT_SETTINGS = ("self", "task", "render_mode", "render_size", "privileged")
#: What each family's info holds that a learning agent must not read: only privileged agents get it
#: (the envs leave it out unless made with ``privileged=True``; the loop drops it too).
PRIVILEGED_INFO = {"metaworld": ("state", "variation"), "synthetic": ("latent",)}


def is_privileged(agent: Any) -> bool:
    """Whether ``agent`` reads the true state (``agent.privileged``: the scripted expert, the planner)."""
    return bool(getattr(agent, "privileged", False))


def family_env_kwargs(family: str, env_kwargs: dict[str, Any], privileged: bool) -> dict[str, Any]:
    """``env_kwargs`` for the envs of ``family``, with the true state in their info only if ``privileged``."""
    out = {k: v for k, v in env_kwargs.items() if k != "privileged"}
    out["privileged"] = bool(privileged)
    return out


def scored_by(family: str) -> str:
    """How the protocol scores a family's episodes: ``"success"``, or ``"return"`` where its envs report no success.

    CompSynth tasks have no goal: their episodes are scored by return, and their success is
    recorded as not applicable (``None``), never as a failure.
    """
    return "success" if getattr(env_class(family), "reports_success", True) else "return"


def resolved_env_kwargs(env_kwargs: dict[str, Any], family: str = "metaworld") -> dict[str, Any]:
    """Every environment setting that affects results: the given ones over the env's defaults."""
    params = inspect.signature(env_class(family).__init__).parameters
    settings = {k: p for k, p in params.items() if k not in _NOT_SETTINGS and p.kind is p.POSITIONAL_OR_KEYWORD}
    unknown = sorted(set(env_kwargs) - set(settings) - {"render_mode", "render_size", "privileged"})
    if unknown:
        raise ValueError(f"unknown environment settings {unknown}; allowed: {', '.join(sorted(settings))}")
    out = {k: p.default for k, p in settings.items() if p.default is not inspect.Parameter.empty}
    out.update({k: v for k, v in env_kwargs.items() if k != "privileged"})  # stamped on its own
    return {k: list(v) if isinstance(v, tuple) else v for k, v in out.items()}


def _versions() -> dict[str, str]:
    out = {}
    for pkg in ("compenv", "metaworld", "mujoco", "gymnasium", "numpy"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def make_stamp(
    split: Split, env_kwargs: dict[str, Any], agent: Any, privileged: bool | None = None, **extra: Any
) -> dict[str, Any]:
    """What affects results: split, environment settings, versions, renderer, agent, date."""
    backend = None
    if split.family == "metaworld" and env_kwargs.get("obs_mode", "pixels") != "state":
        from compenv.envs.rendering import gl_backend

        backend = gl_backend()
    stamp = {
        "split": split.name,
        "split_digest": split.digest,
        "env_kwargs": env_kwargs,
        "versions": _versions(),
        "render": {"backend": backend, "quality": env_kwargs.get("render_quality")},
        "agent": describe(agent),
        "privileged": is_privileged(agent) if privileged is None else bool(privileged),
        "scored_by": scored_by(split.family),
        "date": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
    }
    stamp.update(extra)
    return stamp


def _slot(value: Any, i: int) -> Any:
    if isinstance(value, dict):
        return {k: _slot(v, i) for k, v in value.items()}
    return value[i]


def _slot_info(info: dict[str, Any], i: int, hide: Sequence[str] = ()) -> dict[str, Any]:
    return {k: _slot(v, i) for k, v in info.items() if not k.startswith("_") and k not in hide}


def _checked_action(action: Any, space: gym.Space, task: str, step: int, episode: int) -> np.ndarray:
    """The agent's action as the env's action space wants it, or an error naming task and step."""
    where = f"task {task!r}, episode {episode}, step {step}"
    if isinstance(space, gym.spaces.Discrete):
        arr = np.asarray(action)
        if arr.size != 1 or not np.issubdtype(arr.dtype, np.integer) or not space.contains(int(arr.reshape(()))):
            raise AgentActionError(f"{where}: the agent returned {action!r}; expected an int in [0, {space.n})")
        return arr.reshape(()).astype(np.int64)
    try:
        arr = np.asarray(action, dtype=space.dtype)
    except (TypeError, ValueError) as err:
        raise AgentActionError(f"{where}: the agent returned {action!r}, not an array of shape {space.shape}") from err
    if arr.shape != space.shape:
        raise AgentActionError(f"{where}: the agent returned an action of shape {arr.shape}; expected {space.shape}")
    if not np.all(np.isfinite(arr)):
        raise AgentActionError(f"{where}: the agent returned a non-finite action {arr.tolist()}")
    return arr


def run_episodes(
    agent: Any,
    tasks: Sequence[str | TaskSpec],
    episodes: int,
    seed: int,
    digest: str,
    vectorization_mode: str = "sync",
    num_envs: int | None = None,
    progress: bool | tqdm = True,
    batched: bool = True,
    run: str | None = None,
    privileged: bool = False,
    stepping: str = "lockstep",
    **env_kwargs: Any,
) -> list[EpisodeRecord]:
    """Run ``episodes`` episodes of every task, ``num_envs`` tasks side by side (default: all).

    With ``batched`` (the default) an agent with ``start_batch`` and ``act_batch`` acts for all the
    tasks side by side in one call per step (:func:`acts_batched`); otherwise each task's own copy
    of the agent is asked with ``act``. The agent reads the true state (``PRIVILEGED_INFO``) only
    if ``privileged``. ``stepping`` is one of :data:`STEPPINGS` (:func:`resolve_stepping`); with
    ``"episodes"``, ``num_envs`` is the number of worker processes (default: one per CPU, at most
    one per task) and every agent acts with ``act``.
    """
    specs = [get_task(t) for t in tasks]
    if len({s.family for s in specs}) > 1:
        raise ValueError(f"tasks of one family at a time, got {sorted({s.family for s in specs})}")
    if num_envs is not None:
        num_envs = int_at_least("num_envs", num_envs, 1)
    stepping, blob = _stepping_and_blob(agent, vectorization_mode, stepping, batched)
    own_bar = not isinstance(progress, tqdm)
    bar = tqdm(total=len(specs) * episodes, desc="episodes", unit="ep", disable=not progress) if own_bar else progress
    records: list[EpisodeRecord] = []
    kwargs = family_env_kwargs(specs[0].family, env_kwargs, privileged) if specs else {}
    hide = () if privileged or not specs else PRIVILEGED_INFO.get(specs[0].family, ())
    try:
        if stepping == "episodes" and vectorization_mode == "async":
            workers = min(len(specs), num_envs or usable_cpus())
            records = _run_in_workers(blob, specs, episodes, seed, digest, bar, hide, kwargs, workers)
        elif stepping == "episodes":
            for spec in specs:
                records += _run_chunk(agent, [spec], episodes, seed, digest, "sync", bar, False, hide, kwargs)
        else:
            size = num_envs or len(specs)
            for start in range(0, len(specs), size):
                chunk = specs[start : start + size]
                records += _run_chunk(
                    agent, chunk, episodes, seed, digest, vectorization_mode, bar, batched, hide, kwargs
                )
    finally:
        if own_bar:
            bar.close()
    if run is not None:
        records = [dataclasses.replace(r, run=run) for r in records]
    order = {s.name: i for i, s in enumerate(specs)}
    return sorted(records, key=lambda r: (order[r.task], r.episode))


def copyable(agent: Any) -> bool:
    """Whether ``agent`` says it can be copied into worker processes: it has a ``clone()`` method
    (and must then pickle: :func:`resolve_stepping` checks). The random, expert and planner
    reference agents have one; so do MT-SAC's and WM3C's."""
    return callable(getattr(agent, "clone", None))


def _agent_blob(agent: Any) -> tuple[bytes | None, str | None]:
    """``agent`` pickled, or ``None`` and why not."""
    try:
        return pickle.dumps(agent, protocol=pickle.HIGHEST_PROTOCOL), None
    except Exception as err:  # pickling raises many kinds (PicklingError, TypeError, AttributeError)
        return None, f"{type(err).__name__}: {err}"


def _stepping_and_blob(agent: Any, mode: str, stepping: str, batched: bool) -> tuple[str, bytes | None]:
    if mode not in VECTORIZATION_MODES:
        raise ValueError(f"unknown vectorization_mode {mode!r}; allowed: {', '.join(VECTORIZATION_MODES)}")
    if stepping not in STEPPINGS:
        raise ValueError(f"unknown stepping {stepping!r}; allowed: {', '.join(STEPPINGS)}")
    if stepping == "lockstep" or (stepping == "auto" and (mode == "sync" or (batched and acts_batched(agent)))):
        return "lockstep", None
    if not copyable(agent):
        if stepping == "auto":
            return "lockstep", None
        raise ValueError(
            f"stepping='episodes' runs each task on its own copy of the agent, and {describe(agent)} has no "
            "clone() method to say it can be copied: add one, or use stepping='lockstep'"
        )
    if mode == "sync":  # the copies stay in this process
        return "episodes", None
    blob, why = _agent_blob(agent)
    if blob is None:
        if stepping == "auto":
            return "lockstep", None
        raise ValueError(
            f"stepping='episodes' with vectorization_mode='async' sends a copy of the agent to each worker "
            f"process by pickle, and {describe(agent)} does not pickle ({why}): use stepping='lockstep'"
        )
    return "episodes", blob


def resolve_stepping(agent: Any, vectorization_mode: str = "sync", stepping: str = "auto", batched: bool = True) -> str:
    """The stepping (``"lockstep"`` or ``"episodes"``) that ``stepping`` (one of :data:`STEPPINGS`) means for ``agent``.

    ``"auto"``: ``"episodes"`` with ``vectorization_mode="async"`` for an agent that can be copied
    (:func:`copyable`, and it pickles) unless it acts batched (``batched`` and :func:`acts_batched`:
    there one forward pass for all tasks is what pays), else ``"lockstep"``. ``"episodes"`` asked for
    an agent that cannot be copied is an error naming why.
    """
    return _stepping_and_blob(agent, vectorization_mode, stepping, batched)[0]


def acts_batched(agent: Any) -> bool:
    """Whether ``agent`` has the batched interface: ``start_batch(tasks)`` when the envs side by side
    start an episode together, then ``act_batch(obs, infos) -> actions`` once per step, with ``obs``
    stacked over the envs (as the vector env gives it) and ``infos`` a list of each env's info."""
    return callable(getattr(agent, "start_batch", None)) and callable(getattr(agent, "act_batch", None))


def _batch_actions(agent, obs, info, n: int, done: np.ndarray, space, specs, lengths, ep, hide=()) -> np.ndarray:
    """One ``act_batch`` call for all ``n`` envs; the actions of envs whose episode ended are dropped."""
    where = f"tasks {[s.name for s in specs]}, episode {ep}, step {int(lengths.max()) + 1}"
    raw = np.asarray(agent.act_batch(obs, [_slot_info(info, j, hide) for j in range(n)]))
    if raw.shape[:1] != (n,):
        raise AgentActionError(f"{where}: act_batch returned actions of shape {raw.shape}; expected ({n}, ...)")
    actions = np.zeros((n, *space.shape), dtype=space.dtype)
    for j in np.flatnonzero(~done):
        actions[j] = _checked_action(raw[j], space, specs[j].name, int(lengths[j]) + 1, ep)
    return actions


def _run_chunk(agent, specs, episodes, seed, digest, mode, bar, batched, hide, env_kwargs) -> list[EpisodeRecord]:
    n = len(specs)
    with_success = [scored_by(s.family) == "success" for s in specs]
    batched = batched and acts_batched(agent)
    # one copy acts for the whole chunk, or one per env: the caller's agent is never changed
    agents = per_env_copies(agent, 1 if batched else n)
    if batched and agents[0] is agent:
        agents = [agent.clone() if hasattr(agent, "clone") else copy.deepcopy(agent)]
    vec = make_task_vec(specs, mode, **env_kwargs)
    space = vec.single_action_space
    records = []
    try:
        for ep in range(episodes):
            bar.set_postfix_str(f"{', '.join(s.name for s in specs)[:60]} ep {ep + 1}/{episodes}")
            seeds = [episode_seed(digest, s.name, ep, seed) for s in specs]
            if batched:
                agents[0].start_batch(list(specs))
            else:
                for a, spec in zip(agents, specs, strict=True):
                    start_episode(a, spec)
            # Meta-World's 50 pre-sampled variations: episode i meets variation i % 50, on every task
            options = {"variation": ep % 50} if env_kwargs.get("variations") == "metaworld" else None
            obs, info = vec.reset(seed=seeds, options=options)
            done = np.zeros(n, dtype=bool)
            returns, lengths = np.zeros(n), np.zeros(n, dtype=int)
            first: list[int | None] = [None] * n
            while not done.all():
                if batched:
                    actions = _batch_actions(agents[0], obs, info, n, done, space, specs, lengths, ep, hide)
                else:
                    actions = np.zeros((n, *space.shape), dtype=space.dtype)
                    for j in range(n):
                        if not done[j]:
                            raw = agents[j].act(_slot(obs, j), _slot_info(info, j, hide))
                            actions[j] = _checked_action(raw, space, specs[j].name, int(lengths[j]) + 1, ep)
                obs, reward, terminated, truncated, info = vec.step(actions)
                for j in np.flatnonzero(~done):
                    returns[j] += float(reward[j])
                    lengths[j] += 1
                    if with_success[j] and first[j] is None and bool(info["success"][j]):
                        first[j] = int(lengths[j])
                    done[j] = bool(terminated[j] or truncated[j])
            for j, spec in enumerate(specs):
                records.append(
                    EpisodeRecord(
                        task=spec.name,
                        episode=ep,
                        seed=seed,
                        reset_seed=seeds[j],
                        success=(first[j] is not None) if with_success[j] else None,
                        episode_return=float(returns[j]),
                        length=int(lengths[j]),
                        first_success_step=first[j],
                    )
                )
            bar.update(n)
    finally:
        vec.close()
    return records


class _PipeBar:
    """The progress bar of :func:`_run_chunk` in a worker: each finished episode is told to the parent."""

    def __init__(self, conn: Any):
        self.conn = conn

    def set_postfix_str(self, text: str) -> None:
        pass

    def update(self, n: int) -> None:
        self.conn.send(("progress", n))


def _episode_worker(conn, blob, episodes, seed, digest, hide, env_kwargs) -> None:
    """A worker process of ``stepping="episodes"``: run whole tasks (all their episodes, in order) on a fresh
    copy of the agent each, until told to stop (``None``)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's: it ends the workers
    bar = _PipeBar(conn)
    while True:
        unit = conn.recv()
        if unit is None:
            return
        index, task = unit
        try:
            spec = get_task(task)
            agent = pickle.loads(blob)  # the agent as given, as each task gets it in lockstep
            records = _run_chunk(agent, [spec], episodes, seed, digest, "sync", bar, False, hide, env_kwargs)
        except Exception as err:
            try:
                raised = pickle.dumps(err)
                pickle.loads(raised)
            except Exception:
                raised = pickle.dumps(RuntimeError(f"{type(err).__name__}: {err}"))
            conn.send(("error", index, raised, traceback.format_exc()))
            return
        conn.send(("done", index, records))


def usable_cpus() -> int:
    """The CPUs this process may run on (its affinity where the OS has one): the default worker count."""
    try:
        return len(os.sched_getaffinity(0)) or 1
    except AttributeError:  # no sched_getaffinity (macOS, Windows)
        return os.cpu_count() or 1


def _run_in_workers(blob, specs, episodes, seed, digest, bar, hide, env_kwargs, workers) -> list[EpisodeRecord]:
    """Each task's episodes run whole in one of ``workers`` spawned processes, handed out as workers free up."""
    ctx = multiprocessing.get_context("spawn")  # fresh processes: no GL state inherited (see make_task_vec)
    pending = deque(enumerate(specs))
    conns, procs, running = [], [], {}  # running: worker -> (index, task name)
    results: dict[int, list[EpisodeRecord]] = {}

    def send(w: int, message: Any) -> None:
        try:
            conns[w].send(message)
        except OSError:  # the worker is gone (BrokenPipeError): its sentinel says so below
            pass

    def hand_out(w: int) -> None:
        if pending:
            index, spec = pending.popleft()
            running[w] = (index, spec.name)
            send(w, (index, spec.name))  # a TaskSpec does not pickle (its tokens' mappingproxy)
        else:
            running.pop(w, None)
            send(w, None)

    def handle(w: int, message: tuple) -> None:
        kind = message[0]
        if kind == "progress":
            bar.update(message[1])
        elif kind == "done":
            results[message[1]] = message[2]
            hand_out(w)
        else:
            _, index, raised, trace = message
            err = pickle.loads(raised)
            err.add_note(f"(in the evaluation worker of task {specs[index].name!r}; its traceback:)\n{trace}")
            raise err

    def receive(w: int) -> tuple | None:
        try:
            return conns[w].recv() if conns[w].poll() else None
        except (EOFError, OSError):  # the worker is gone: its sentinel says so
            return None

    try:
        with spawning_workers():
            for w in range(workers):
                parent_conn, child_conn = ctx.Pipe()
                proc = ctx.Process(
                    target=_episode_worker,
                    args=(child_conn, blob, episodes, seed, digest, hide, env_kwargs),
                    name=f"compenv-eval-{w}",
                    daemon=True,
                )
                proc.start()
                child_conn.close()
                conns.append(parent_conn)
                procs.append(proc)
        for w in range(workers):
            hand_out(w)
        while running:
            bar.set_postfix_str(", ".join(name for _, name in running.values())[:60])
            busy = list(running)
            ready = set(wait_for([conns[w] for w in busy] + [procs[w].sentinel for w in busy]))
            for w in busy:
                if conns[w] not in ready and procs[w].sentinel not in ready:
                    continue
                while w in running and (message := receive(w)) is not None:
                    handle(w, message)
                if w in running and not procs[w].is_alive():
                    if procs[w].exitcode == UNGUARDED_MAIN_EXIT:
                        raise UnguardedMainError()
                    raise RuntimeError(
                        f"the evaluation worker of task {running[w][1]!r} ended (exit code "
                        f"{procs[w].exitcode}) before its episodes were done"
                    )
    finally:
        for w in range(len(conns)):
            send(w, None)
        for proc in procs:
            proc.join(5)
            if proc.is_alive():
                proc.terminate()
                proc.join()
        for conn in conns:
            conn.close()
    return [r for index in sorted(results) for r in results[index]]


def check_env_kwargs(spec: TaskSpec, env_kwargs: dict[str, Any]) -> None:
    """Build one env of ``spec`` with ``env_kwargs`` (nothing rendered), so that a bad setting fails here,
    before any worker process or progress bar starts."""
    make(spec.name, **env_kwargs).close()


def _phase_tasks(split: Split, phase: str, only: Sequence[str] | None = None) -> list[TaskSpec]:
    """The tasks of ``phase`` (``"train"``, ``"test"`` or ``"all"``), or just those named in ``only``."""
    if phase not in EVAL_PHASES:
        raise ValueError(f"unknown phase {phase!r}; allowed: {', '.join(EVAL_PHASES)}")
    specs = split.tasks(None if phase == "all" else phase)
    if only is None:
        return specs
    names = [get_task(t).name for t in only]
    missing = [n for n in names if n not in {s.name for s in specs}]
    if missing:
        raise ValueError(
            f"not {phase} tasks of split {split.name!r}: {missing}; its {phase} tasks: {[s.name for s in specs]}"
        )
    return [s for s in specs if s.name in set(names)]


def _split_info(split: Split, specs: Sequence[TaskSpec]) -> dict[str, Any]:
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
    vectorization_mode: str = "sync",
    num_envs: int | None = None,
    tasks: Sequence[str] | None = None,
    progress: bool = True,
    batched: bool = True,
    run: str | None = None,
    stepping: str = "auto",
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
    """
    episodes = int_at_least("episodes", episodes, 1)
    seed = int_at_least("seed", seed, 0)
    if num_envs is not None:
        int_at_least("num_envs", num_envs, 1)
    if vectorization_mode not in VECTORIZATION_MODES:
        raise ValueError(
            f"unknown vectorization_mode {vectorization_mode!r}; allowed: {', '.join(VECTORIZATION_MODES)}"
        )
    if stepping not in STEPPINGS:
        raise ValueError(f"unknown stepping {stepping!r}; allowed: {', '.join(STEPPINGS)}")
    if vectorization_mode == "async":
        refuse_unguarded_main()  # a spawned worker re-running an unguarded main stops before any work
    sp = load_split(split)
    specs = _phase_tasks(sp, phase, tasks)
    resolved = resolved_env_kwargs(env_kwargs, sp.family)
    agent = as_agent(agent, seed=seed, env_kwargs=resolved)
    privileged = is_privileged(agent) or bool(env_kwargs.pop("privileged", False))
    check_env_kwargs(specs[0], family_env_kwargs(sp.family, env_kwargs, privileged))
    run = run if run is not None else getattr(agent, "run_id", None)
    run = None if run is None else str(run)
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
    )
    records = run_episodes(
        agent,
        specs,
        episodes,
        seed,
        sp.digest,
        vectorization_mode,
        num_envs,
        progress,
        batched,
        run,
        privileged,
        stepping,
        **env_kwargs,
    )
    return Report(split=_split_info(sp, specs), episodes=records, stamp=stamp)


def evaluate_adaptation(
    agent: Any,
    split: str | os.PathLike | Split = "wm3c",
    budgets: Sequence[int] = (0, 10_000, 50_000, 250_000),
    episodes: int = 10,
    seed: int = 0,
    tasks: Sequence[str] | None = None,
    progress: bool = True,
    **env_kwargs: Any,
) -> AdaptationReport:
    """For each test task: zero-shot evaluation, then ``agent.adapt(task, env, steps)`` in increments
    up to each budget (on a fresh env of that task only), evaluating after each.

    Every test task starts from a copy of the agent as given, so no test task's data reaches
    another, and each evaluation runs on a copy of the adapted agent, so evaluation episodes never
    reach its adaptation. The env handed to ``adapt`` has been reset with a seed derived from the
    split, task, budget and ``seed`` (never one of the evaluation episodes' seeds). Agents without
    ``adapt`` are evaluated zero-shot only, and the report says so. Curves are of success (CompMW)
    or of mean return (CompSynth), as :func:`scored_by` says.
    """
    budgets = [int(b) for b in budgets]
    if any(b < 0 for b in budgets) or budgets != sorted(set(budgets)):
        raise ValueError(f"budgets must be increasing non-negative step counts, got {list(budgets)}")
    if not budgets or budgets[0] != 0:
        budgets = [0, *budgets]
    episodes = int_at_least("episodes", episodes, 1)
    seed = int_at_least("seed", seed, 0)
    sp = load_split(split)
    specs = _phase_tasks(sp, "test", tasks)
    resolved = resolved_env_kwargs(env_kwargs, sp.family)
    base = as_agent(agent, seed=seed, env_kwargs=resolved)
    privileged = is_privileged(base) or bool(env_kwargs.pop("privileged", False))
    adapt_env_kwargs = family_env_kwargs(sp.family, env_kwargs, privileged)
    check_env_kwargs(specs[0], adapt_env_kwargs)
    adapted = hasattr(base, "adapt")
    plan = budgets if adapted else [0]
    bar = tqdm(total=len(specs) * len(plan) * episodes, desc="adaptation", unit="ep", disable=not progress)
    curves: dict[str, list[dict[str, Any]]] = {}
    try:
        for spec in specs:
            learner = base.clone() if hasattr(base, "clone") else copy.deepcopy(base)
            done_steps, rows = 0, []
            for budget in plan:
                if budget > done_steps:
                    env = make(spec.name, **adapt_env_kwargs)
                    # seeded, and apart from every evaluation episode's seed: reproducible curves
                    env.reset(seed=episode_seed(sp.digest, f"adapt|{spec.name}", budget, seed))
                    try:
                        learner.adapt(spec, env, budget - done_steps)
                    finally:
                        env.close()
                    done_steps = budget
                records = run_episodes(
                    learner, [spec], episodes, seed, sp.digest, progress=bar, privileged=privileged, **env_kwargs
                )
                rows.append(curve_point(budget, records))
            curves[spec.name] = rows
    finally:
        bar.close()
    stamp = make_stamp(sp, resolved, base, privileged, phases=["test"], seeds=[seed], episodes_per_task=episodes)
    return AdaptationReport(_split_info(sp, specs), budgets, curves, adapted, stamp)
