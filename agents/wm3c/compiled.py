"""torch.compile for WM3C's update: the switch (``--compile auto|on|off``), the check, the fallback.

What is compiled, each a fixed graph of static shapes without host synchronisation (forward and
backward): the bodies of the two recurrent loops of an update, the filtering step of the world
model's sequence (:meth:`agents.wm3c.world_model.WorldModel.observe_step`) and the imagined step of
the behaviour (:meth:`agents.wm3c.behavior.Behavior.imagine_step`: the policy's features, the
actor's sample and the prior transition); and the losses around them, the world model's decoder,
heads and KL terms (:meth:`~agents.wm3c.world_model.WorldModel.head_losses`) and the behaviour's
critic targets and actor-critic losses (:meth:`~agents.wm3c.behavior.Behavior.targets`,
:meth:`~agents.wm3c.behavior.Behavior.losses`), where most of the small ops outside the loops
are. The loops themselves stay in Python, so that a graph is one step: each compiles once per
process (inductor's FX graph cache, on by default, keeps the compiled kernels between runs). The
encoder, the masks and features, the return normalizer and the optimizers run eagerly.

``auto`` compiles where inductor can (a C++ compiler and Python's headers on CPU, Triton on GPU)
and otherwise runs eagerly after a one-line message saying why; ``on`` makes that an error; ``off``
runs eagerly; ``cudagraphs`` (GPU only) compiles with ``mode="reduce-overhead"``, CUDA graphs of
the steps, which save the kernels' launch time where the steps' tensors are small. Random draws
inside compiled code use eager's generator (inductor's ``fallback_random``), so that a compiled run
draws the same numbers as an eager one.
"""

from __future__ import annotations

import functools
import importlib.util
import os
import shutil
import sys
import sysconfig
import time
from collections.abc import Callable
from typing import Any

import torch

__all__ = [
    "COMPILE_MODES",
    "PRECISIONS",
    "CompileReport",
    "CompileTimer",
    "compile_unavailable",
    "compiled",
    "host_scalars",
    "setup_compile",
]

#: the values of ``--compile``
COMPILE_MODES = ("auto", "on", "off", "cudagraphs")
#: the values of ``--precision``: float32, or bf16 autocast (:meth:`agents.wm3c.loop.OnlineLoop.autocast`)
PRECISIONS = ("float32", "bf16")


def compile_unavailable(device: str) -> str | None:
    """Why torch.compile (inductor) cannot run on ``device`` here, or None when it can."""
    if not hasattr(torch, "compile") or importlib.util.find_spec("torch._inductor") is None:
        return f"torch {torch.__version__} has no inductor"
    import torch._dynamo.config as dynamo_config

    if dynamo_config.disable:
        return "torch.compile is disabled (TORCH_COMPILE_DISABLE=1)"
    if sys.platform == "win32":
        return "inductor is not supported on Windows here"
    if device.startswith("cuda"):
        if importlib.util.find_spec("triton") is None:
            return "triton is not installed (inductor's GPU code generator)"
        return None
    cxx = os.environ.get("CXX") or shutil.which("g++") or shutil.which("c++") or shutil.which("clang++")
    if cxx is None:
        return "no C++ compiler found (g++, c++ or clang++ on PATH, or $CXX)"
    include = sysconfig.get_paths().get("include") or ""
    if not os.path.exists(os.path.join(include, "Python.h")):
        return f"Python's C headers are missing ({include}/Python.h; install python3-dev)"
    return None


@functools.cache
def _compiled_fn(fn: Callable, mode: str | None) -> Callable:
    return torch.compile(fn, dynamic=False, mode=mode)


#: torch.compile's mode of each kind of compiled module (``module.compiled``): inductor's default on
#: CPU and GPU, and CUDA graphs (``--compile cudagraphs``) on GPU
_MODES: dict[str, str | None] = {"cpu": None, "cuda": None, "cudagraphs": "reduce-overhead"}


def compiled(fn: Callable, on: bool | str) -> Callable:
    """``fn`` itself, or (``on``: ``"cpu"``, ``"cuda"`` or ``"cudagraphs"``) its compiled version, made
    once per process and shared by every module that calls it (``fn`` takes the module first)."""
    if not on:
        return fn
    return _compiled_fn(fn, _MODES[str(on)])


class CompileReport(dict):
    """What ``--compile`` asked for and what runs: ``{"requested", "active", "reason", "device",
    "threads"}``, stamped in a run's ``run.json``; ``compile_s`` is added by the first update."""

    @property
    def active(self) -> bool:
        return bool(self["active"])


def setup_compile(
    mode: str, device: str, modules: list[Any], echo: Callable[[str], Any] | None = print
) -> CompileReport:
    """Switch the ``modules`` (a world model, a behaviour) to their compiled steps per ``mode``.

    ``auto`` compiles on CUDA and runs eagerly on CPU, where compiling takes minutes per process for a
    modest gain (``benchmarks/README.md``), and falls back to eager with a one-line message (through
    ``echo``) when inductor cannot run; ``on`` compiles on CPU too and raises ``ValueError`` where
    inductor cannot run; ``off`` runs eagerly."""
    if mode not in COMPILE_MODES:
        raise ValueError(f"--compile must be one of {', '.join(COMPILE_MODES)}, got {mode!r}")
    kind = "cuda" if str(device).startswith("cuda") else "cpu"
    if mode == "cudagraphs" and kind != "cuda":
        raise ValueError(f"--compile cudagraphs needs a CUDA device, got device {device!r}")
    if mode == "off":
        reason = "--compile off"
    elif mode == "auto" and kind == "cpu":
        reason = "--compile auto compiles on CUDA only (--compile on compiles on the CPU too)"
    else:
        reason = compile_unavailable(kind)
    if reason is not None and mode == "cudagraphs":
        raise ValueError(f"--compile cudagraphs, but torch.compile cannot run here: {reason}")
    if reason is not None and mode == "on":
        raise ValueError(f"--compile on, but torch.compile cannot run here: {reason}")
    active = reason is None
    if reason is not None and mode == "auto" and echo is not None:
        echo(f"wm3c: running eagerly (no torch.compile): {reason}")
    if active:
        import torch._inductor.config as inductor_config

        inductor_config.fallback_random = True  # the same random draws as eager
    graph = "cudagraphs" if mode == "cudagraphs" else kind
    for module in modules:
        module.compiled = graph if active else False
    return CompileReport(
        requested=mode,
        active=active,
        reason=reason,
        device=kind,
        threads=torch.get_num_threads(),
        mode=_MODES[graph] if active else None,
    )


class CompileTimer:
    """Times the first update of a compiled run (the compilation) apart from the rest."""

    def __init__(self, report: CompileReport | None):
        self.report, self.pending = report, bool(report and report.active)
        self.stamped = False  # whether the caller has recorded the compile time

    def __enter__(self) -> CompileTimer:
        self.start = time.perf_counter()
        return self

    def __exit__(self, *exc: Any) -> None:
        if self.pending and self.report is not None:
            self.report["compile_s"] = round(time.perf_counter() - self.start, 2)
            self.pending = False


def host_scalars(metrics: dict[str, Any]) -> dict[str, Any]:
    """``metrics`` with its tensor values (0-d) as floats, copied to the host at once: one device
    synchronisation per update instead of one per logged number."""
    keys = [k for k, v in metrics.items() if isinstance(v, torch.Tensor)]
    if keys:
        values = torch.stack([metrics[k].detach().float().reshape(()) for k in keys]).tolist()
        metrics.update(zip(keys, values, strict=True))
    return metrics
