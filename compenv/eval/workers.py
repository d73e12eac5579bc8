"""The worker pool of ``stepping="episodes"``: whole tasks run in spawned processes, each on its own agent copy;
and the choice of stepping (:func:`resolve_stepping`: whether an agent can run there).

Each worker receives the agent pickled once and the :class:`~compenv.eval.loop.EpisodePlan`, then
task names one at a time; it runs the task's episodes in order on a fresh copy (as lockstep gives
every task the agent as given), so the records are the same as in lockstep to the last digit.
Each finished episode, the records of each finished task and errors (with the worker's
traceback) come back through a pipe; Ctrl-C is the parent's, which ends the workers.
"""

from __future__ import annotations

import multiprocessing
import os
import pickle
import signal
import traceback
from collections import deque
from collections.abc import Callable, Sequence
from multiprocessing.connection import wait as wait_for
from typing import Any

from compenv.envs.vector import UNGUARDED_MAIN_EXIT, VECTORIZATION_MODES, UnguardedMainError, spawning_workers
from compenv.eval.agent_api import acts_batched, copyable, describe
from compenv.eval.loop import EpisodePlan, run_chunk
from compenv.eval.report import EpisodeRecord
from compenv.tasks.catalog import TaskSpec, get_task

#: How the episodes of tasks side by side are stepped (module docstring): ``"auto"`` picks
#: ``"episodes"`` with ``vectorization_mode="async"`` for an agent that can be copied (``clone()``,
#: picklable) and does not act batched, else ``"lockstep"``.
STEPPINGS = ("auto", "lockstep", "episodes")


def _agent_blob(agent: Any) -> tuple[bytes | None, str | None]:
    """``agent`` pickled, or ``None`` and why not."""
    try:
        return pickle.dumps(agent, protocol=pickle.HIGHEST_PROTOCOL), None
    except Exception as err:  # pickling raises many kinds (PicklingError, TypeError, AttributeError)
        return None, f"{type(err).__name__}: {err}"


def check_modes(mode: str, stepping: str) -> None:
    """Refuse an unknown ``vectorization_mode`` or ``stepping``, naming the allowed ones."""
    if mode not in VECTORIZATION_MODES:
        raise ValueError(f"unknown vectorization_mode {mode!r}; allowed: {', '.join(VECTORIZATION_MODES)}")
    if stepping not in STEPPINGS:
        raise ValueError(f"unknown stepping {stepping!r}; allowed: {', '.join(STEPPINGS)}")


def stepping_and_blob(agent: Any, mode: str, stepping: str, batched: bool) -> tuple[str, bytes | None]:
    """The stepping :func:`resolve_stepping` picks, and the agent pickled for the workers where they run it."""
    check_modes(mode, stepping)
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
    return stepping_and_blob(agent, vectorization_mode, stepping, batched)[0]


class _NoBar:
    """A worker's progress bar: the parent counts the episodes it is told of."""

    def set_postfix_str(self, text: str) -> None:
        pass

    def update(self, n: int) -> None:
        pass


def _episode_worker(conn: Any, blob: bytes, plan: EpisodePlan) -> None:
    """A worker process of ``stepping="episodes"``: run whole tasks (all their episodes, in order) on a fresh
    copy of the agent each, until told to stop (``None``)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's: it ends the workers
    bar = _NoBar()
    while True:
        unit = conn.recv()
        if unit is None:
            return
        index, task = unit
        try:
            spec = get_task(task)
            agent = pickle.loads(blob)  # the agent as given, as each task gets it in lockstep
            records = run_chunk(agent, [spec], plan, bar, lambda r, i=index: conn.send(("episode", i, r)))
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


def run_in_workers(
    blob: bytes,
    specs: Sequence[TaskSpec],
    plan: EpisodePlan,
    bar: Any,
    workers: int,
    on_episode: Callable[[EpisodeRecord], None] | None = None,
) -> list[EpisodeRecord]:
    """Each task's episodes of ``plan`` run whole in one of ``workers`` spawned processes, each on a fresh
    copy of the agent pickled in ``blob``, tasks handed out as workers free up; ``bar`` counts the
    episodes, and ``on_episode`` is handed each record as a worker tells of it (as its episode ends)."""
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
        if kind == "episode":
            bar.update(1)
            if on_episode is not None:
                on_episode(message[2])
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
                    args=(child_conn, blob, plan),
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
