"""``compenv.envs.vector``: the async vector env's forced close after an interruption."""

from __future__ import annotations

import os
import signal

import numpy as np

from compenv.envs.vector import make_task_vec


def test_a_forced_close_with_a_pending_step_and_a_dead_worker_closes_without_reading():
    # the state an interrupted async evaluation leaves: a step sent, its reply never read, and a
    # worker gone (Ctrl-C reaches the workers too); Gymnasium's own forced close reads the pending
    # reply first and fails there (EOFError)
    vec = make_task_vec(["synth-000", "synth-012"], "async")
    vec.reset(seed=[0, 1])
    vec.step_async(np.zeros(2, dtype=vec.single_action_space.dtype))
    gone = vec.processes[0]
    os.kill(gone.pid, signal.SIGKILL)
    gone.join(timeout=30)
    assert not gone.is_alive()
    vec.close(terminate=True)
    assert vec.closed
    assert not any(p.is_alive() for p in vec.processes)
    assert all(p.closed for p in vec.parent_pipes)
