"""Vectorized environments over the tasks of a split: one sub-environment per task."""

from __future__ import annotations

import contextlib
import multiprocessing
import os
from collections.abc import Iterator, Sequence
from functools import partial
from typing import Any

import gymnasium as gym

from compenv.tasks.catalog import TaskSpec, get_task
from compenv.tasks.splits import Split, load_split

VECTORIZATION_MODES = ("sync", "async")
#: Set in the environment of the worker processes compenv starts, so that a worker which re-runs an
#: unguarded main module leaves quietly and the parent alone says why (:func:`refuse_unguarded_main`).
SPAWNED_BY_COMPENV = "COMPENV_SPAWNED_WORKER"
#: The exit code of such a worker.
UNGUARDED_MAIN_EXIT = 87
UNGUARDED_MAIN_MESSAGE = (
    "compenv starts its worker processes with the 'spawn' method, which re-imports your main module "
    "in every worker, and your main module starts workers when it is imported: put the code that "
    'starts them (make_split_vec/make_task_vec with "async", compenv.evaluate with '
    'vectorization_mode="async") under `if __name__ == "__main__":`'
)


class UnguardedMainError(RuntimeError):
    """Worker processes were started from code that runs when the main module is imported."""

    def __init__(self, message: str = UNGUARDED_MAIN_MESSAGE):
        super().__init__(message)


def bootstrapping() -> bool:
    """Whether this process is a spawned child still importing the parent's main module.

    ``multiprocessing`` itself refuses to start a process then (its "bootstrapping phase" error),
    by this same flag of the current process.
    """
    return bool(getattr(multiprocessing.current_process(), "_inheriting", False))


def refuse_unguarded_main() -> None:
    """Call before starting worker processes: in a spawned child re-running an unguarded main module,
    stop here. A worker of compenv's exits quietly with :data:`UNGUARDED_MAIN_EXIT` (its parent raises
    :class:`UnguardedMainError`, once); any other spawned child raises :class:`UnguardedMainError`."""
    if not bootstrapping():
        return
    if os.environ.get(SPAWNED_BY_COMPENV):
        os._exit(UNGUARDED_MAIN_EXIT)
    raise UnguardedMainError()


@contextlib.contextmanager
def spawning_workers() -> Iterator[None]:
    """Mark the processes started inside as compenv's workers (see :func:`refuse_unguarded_main`)."""
    refuse_unguarded_main()
    before = os.environ.get(SPAWNED_BY_COMPENV)
    os.environ[SPAWNED_BY_COMPENV] = "1"
    try:
        yield
    finally:
        if before is None:
            os.environ.pop(SPAWNED_BY_COMPENV, None)
        else:
            os.environ[SPAWNED_BY_COMPENV] = before


def exited_unguarded(processes: Sequence[Any], timeout: float = 10.0) -> bool:
    """After a worker failed to answer: whether one exited as :func:`refuse_unguarded_main` makes it
    (waiting up to ``timeout`` seconds in all for them to end)."""
    import time

    deadline = time.monotonic() + timeout
    for process in processes:
        process.join(max(0.0, deadline - time.monotonic()))
        if process.exitcode == UNGUARDED_MAIN_EXIT:
            return True
    return False


class _AsyncVectorEnv(gym.vector.AsyncVectorEnv):
    """Gymnasium's ``AsyncVectorEnv``, but a main module that starts it unguarded gets one clear error
    (:class:`UnguardedMainError`) instead of each worker's traceback and a ``ConnectionResetError``."""

    def __init__(self, *args: Any, **kwargs: Any):
        with spawning_workers():
            try:
                super().__init__(*args, **kwargs)
            except (EOFError, OSError):  # OSError: ConnectionResetError, BrokenPipeError
                if not exited_unguarded(list(getattr(self, "processes", []))):
                    raise
                self.close(terminate=True)
                raise UnguardedMainError() from None

    def close_extras(self, timeout: float | None = None, terminate: bool = False) -> None:
        """Gymnasium's close; a forced one (``terminate=True``) reads nothing more from the workers.

        Gymnasium's forced close first reads the reply of a pending call. After an interruption
        that read can fail (``EOFError``) instead of closing: the signal's exception may have been
        raised inside the read of a reply, which leaves the pipe's stream half read, or the worker
        may be gone (Ctrl-C reaches the workers too). Forced, the workers are terminated and their
        pipes closed unread.
        """
        if not terminate:
            super().close_extras(timeout=timeout, terminate=False)
            return
        for process in self.processes:
            if process.is_alive():
                process.terminate()
        for pipe in self.parent_pipes:
            if pipe is not None:
                pipe.close()
        for process in self.processes:
            process.join()


def _make_task_env(env_id: str, **env_kwargs: Any) -> gym.Env:
    """``gym.make`` from a module that registers the ids when a spawned worker unpickles it."""
    return gym.make(env_id, **env_kwargs)


def make_task_vec(
    tasks: Sequence[str | TaskSpec],
    vectorization_mode: str = "sync",
    vector_kwargs: dict[str, Any] | None = None,
    **env_kwargs: Any,
) -> gym.vector.VectorEnv:
    """A vector env with one sub-environment per task, in the given order.

    ``"async"`` runs each task in its own process, started with the ``"spawn"`` method unless
    ``vector_kwargs`` says otherwise (each creates its own GL context there); started from code
    that runs when the main module is imported (no ``if __name__ == "__main__":``), it raises
    :class:`UnguardedMainError`. ``vector_kwargs``
    go to Gymnasium's ``SyncVectorEnv``/``AsyncVectorEnv``, ``env_kwargs`` to every sub-environment.
    The task of sub-env ``i`` is ``vec.task_specs[i]``.
    """
    if vectorization_mode not in VECTORIZATION_MODES:
        raise ValueError(
            f"unknown vectorization_mode {vectorization_mode!r}; allowed: {', '.join(VECTORIZATION_MODES)}"
        )
    specs = [get_task(t) for t in tasks]
    if not specs:
        raise ValueError("no tasks to make a vector env of")
    env_fns = [partial(_make_task_env, spec.env_id, **env_kwargs) for spec in specs]
    options = dict(vector_kwargs or {})
    if vectorization_mode == "async":
        # a forked worker inherits the parent's OpenGL driver state (llvmpipe's threads do not
        # survive a fork, so a worker can hang once the parent has rendered): start fresh ones
        options.setdefault("context", "spawn")
        refuse_unguarded_main()
        vec = _AsyncVectorEnv(env_fns, **options)
    else:
        vec = gym.vector.SyncVectorEnv(env_fns, **options)
    vec.task_specs = tuple(specs)
    return vec


def make_split_vec(
    split: str | Split,
    phase: str = "train",
    vectorization_mode: str = "sync",
    vector_kwargs: dict[str, Any] | None = None,
    **env_kwargs: Any,
) -> gym.vector.VectorEnv:
    """A vector env with one sub-environment per task of ``split``'s ``phase``, in split order.

    See :func:`make_task_vec` for the modes and keyword arguments.
    """
    specs = load_split(split).tasks(phase)
    return make_task_vec(specs, vectorization_mode, vector_kwargs, **env_kwargs)
