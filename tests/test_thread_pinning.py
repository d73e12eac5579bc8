"""tests/conftest.py pins every thread pool to one thread, for every test (the suite's time then does
not depend on test order or on the machine's load)."""

from __future__ import annotations

import os

import numpy as np
import pytest

torch = pytest.importorskip("torch")


def test_blas_openmp_and_torch_run_one_thread():
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
        assert os.environ[var] == "1", var
    threadpoolctl = pytest.importorskip("threadpoolctl")
    np.ones((64, 64)) @ np.ones((64, 64))  # make sure numpy's BLAS is loaded
    pools = threadpoolctl.threadpool_info()
    assert pools, "no thread pool found"
    # the variables were set before numpy and torch loaded their BLAS and OpenMP runtimes
    assert {p["internal_api"]: p["num_threads"] for p in pools if p["num_threads"] != 1} == {}
    assert torch.get_num_threads() == 1 and torch.get_num_interop_threads() == 1


@pytest.mark.parametrize("threads", [3, 1])
def test_each_test_starts_on_one_torch_thread_whatever_the_last_one_set(threads):
    assert torch.get_num_threads() == 1  # the autouse fixture reset what the previous case left
    torch.set_num_threads(threads)
