"""The worker pool of ``stepping="episodes"``: whole tasks run in spawned processes, each on its own agent copy.

Each worker receives the agent pickled once and the :class:`~compenv.eval.loop.EpisodePlan`, then
task names one at a time; it runs the task's episodes in order on a fresh copy (as lockstep gives
every task the agent as given), so the records are the same as in lockstep to the last digit.
Progress and errors (with the worker's traceback) come back through a pipe; Ctrl-C is the
parent's, which ends the workers.
"""

from __future__ import annotations

import multiprocessing
import os
import pickle
import signal
import traceback
from collections import deque
from collections.abc import Sequence
from multiprocessing.connection import wait as wait_for
from typing import Any

from compenv.envs.vector import UNGUARDED_MAIN_EXIT, UnguardedMainError, spawning_workers
from compenv.eval.loop import EpisodePlan, run_chunk
from compenv.eval.report import EpisodeRecord
from compenv.tasks.catalog import TaskSpec, get_task


class _PipeBar:
    """A worker's progress bar for :func:`~compenv.eval.loop.run_chunk`: tells the parent of each finished episode."""

    def __init__(self, conn: Any):
        self.conn = conn

    def set_postfix_str(self, text: str) -> None:
        pass

    def update(self, n: int) -> None:
        self.conn.send(("progress", n))


def _episode_worker(conn: Any, blob: bytes, plan: EpisodePlan) -> None:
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
            records = run_chunk(agent, [spec], plan, bar)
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
    blob: bytes, specs: Sequence[TaskSpec], plan: EpisodePlan, bar: Any, workers: int
) -> list[EpisodeRecord]:
    """Each task's episodes of ``plan`` run whole in one of ``workers`` spawned processes, each on a fresh
    copy of the agent pickled in ``blob``, tasks handed out as workers free up; ``bar`` counts episodes."""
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
