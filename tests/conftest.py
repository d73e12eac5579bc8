"""Shared fixtures: small split files, and envs that are always closed.

Threads are pinned here, for every test: OpenMP/OpenBLAS/MKL read their thread counts when the
libraries load, so the variables are set before numpy or torch is imported (this file is the
first project file pytest imports); torch's intra- and inter-op pools are set to one thread at
configure time and again before each test, since some code paths (``torch_threads``, ``--threads``)
change them. On 2 shared cores a test's time then does not depend on test order or load.
torch.compile is disabled likewise (``TORCH_COMPILE_DISABLE``), except in the tests of compilation.
"""

from __future__ import annotations

import os

PINNED_THREADS = "1"
for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = PINNED_THREADS  # subprocesses (CLI tests, vector-env workers) inherit them
# torch.compile off (torch's own switch; ``--compile auto`` then runs eagerly, ``--compile on`` fails):
# compiling takes minutes on a small CPU. tests/agents/wm3c/test_wm3c_compile.py turns it on where it tests it.
os.environ["TORCH_COMPILE_DISABLE"] = "1"

import textwrap  # noqa: E402

import pytest  # noqa: E402

import compenv  # noqa: E402


def _pin_torch_threads(interop: bool = False) -> None:
    try:
        import torch
    except ImportError:  # the suite's env tests run without the agents' extras
        return
    if torch.get_num_threads() != 1:
        torch.set_num_threads(1)
    if interop:
        try:
            torch.set_num_interop_threads(1)
        except RuntimeError:  # allowed only before the first inter-op work
            pass


def pytest_configure(config):
    _pin_torch_threads(interop=True)
    # pytest-xdist declares it; declared here too, so that a run without xdist (`-p no:xdist`) passes --strict-markers
    config.addinivalue_line("markers", "xdist_group(name): run these tests on one pytest-xdist worker")


#: module fixtures that train an agent or run an experiment (tens of seconds each): a test that uses
#: one is ``slow`` (``make test-quick`` leaves it out), whichever test of the module builds it first
SLOW_FIXTURES = frozenset({"smoke", "tiny_run", "run_dir", "mtsac_run", "state_run"})


def _module_fixtures(item) -> set[str]:
    """The module-scoped fixtures that ``item`` uses (pytest's fixture info; none if it has none)."""
    info = getattr(item, "_fixtureinfo", None)
    defs = getattr(info, "name2fixturedefs", {}) or {}
    return {name for name, fixturedefs in defs.items() if fixturedefs and fixturedefs[-1].scope == "module"}


def pytest_collection_modifyitems(config, items):
    for item in items:
        if SLOW_FIXTURES & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.slow)
        # the tests of a module that share a module fixture go to one pytest-xdist worker (`make test`
        # runs `--dist loadgroup`), so that the fixture is built once, not once on each worker
        if _module_fixtures(item):
            item.add_marker(pytest.mark.xdist_group(item.nodeid.split("::")[0]))


@pytest.fixture(scope="session", autouse=True)
def _sb3_log_folder(tmp_path_factory):
    """Plain SB3 models (the side-by-side SAC tests) make a logger folder at each ``learn()``: one in
    the tests' temp dir, not an ``SB3-<time>`` folder in the system's for each call."""
    os.environ["SB3_LOGDIR"] = str(tmp_path_factory.mktemp("sb3-logs"))


@pytest.fixture(autouse=True)
def _pinned_threads():
    """Every test starts with torch on one thread (a previous test may have changed it)."""
    _pin_torch_threads()
    yield


@pytest.fixture
def write_split(tmp_path):
    """Write a split YAML (given as text) into a temporary folder and return its path."""

    def write(text: str, name: str = "split.yaml"):
        path = tmp_path / name
        path.write_text(textwrap.dedent(text))
        return path

    return write


@pytest.fixture
def tiny_split(write_split):
    """A valid three-task split: door-open recombines the open of window-open and the door of door-close."""
    return write_split(
        """
        name: tiny
        family: metaworld
        train: [door-close, window-open]
        test:
          - {task: door-open, kind: recombination}
        """,
        name="tiny.yaml",
    )


@pytest.fixture
def make_env():
    """``compenv.make`` whose envs are closed at the end of the test."""
    made = []

    def make(task, **kwargs):
        env = compenv.make(task, **kwargs)
        made.append(env)
        return env

    yield make
    for env in made:
        env.close()


class _WritesAFile:
    """Pickles as a call of ``open(path, "w")``: unpickling it creates ``path``."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return (open, (self.path, "w"))


def _crafted_checkpoint(path, marker, fmt=2, agent="mtsac"):
    import numpy as np
    import torch

    payload = {"format": fmt, "agent": agent, "config": {}, "step": 0, "modules": {}, "optimizers": {},
               "rng": {"numpy": np.random.get_state()}, "extra": {"hook": _WritesAFile(marker)}}  # fmt: skip
    torch.save(payload, path)
    return path


@pytest.fixture
def crafted_checkpoint():
    """``write(path, marker, fmt=2, agent="mtsac")``: a real checkpoint file whose pickle writes ``marker`` when it is
    unpickled (an object with a ``__reduce__``), as a hostile ``checkpoint.pt`` would."""
    return _crafted_checkpoint
