"""How much of one full-agent update is matrix multiplication, eager and compiled: the bound on what
compiling can gain at a preset's sizes.

For each of eager and compiled (``--compile on``), ``--updates`` updates of ``train_throughput.py
--agent``'s loop (Meta-World shapes, a replay of random episodes, every loss term active) are timed
in CPU seconds (``time.process_time``, after two warm-up updates), then three more run under
``torch.profiler`` for the self CPU time of ``aten::addmm``, ``aten::mm`` and ``aten::bmm`` (the
BLAS calls, which inductor leaves to the same kernels). Compiling can only shrink the rest, so the
compiled update cannot be faster than its GEMM time; the script prints the speed-up that bound
allows beside the measured one.

    python benchmarks/gemm_share.py --preset state --obs state [--updates 6] [--threads 1]
"""

from __future__ import annotations

import argparse
import time

import torch
from train_throughput import agent_loop  # the script's folder is on sys.path

from agents.wm3c.compiled import setup_compile

GEMMS = ("aten::addmm", "aten::mm", "aten::bmm")


def measure(preset: str, obs: str, mode: str, updates: int) -> tuple[float, float]:
    """(median CPU s per update, GEMM CPU s per update) of one loop in ``mode`` (off / on)."""
    from torch.profiler import ProfilerActivity, profile

    loop, _ = agent_loop(preset, obs, {}, "cpu")
    if mode == "on":
        setup_compile("on", "cpu", [loop.model, loop.behavior])
    for _ in range(2):  # warm-up: compilation, lazy allocations
        loop.update()
    times = []
    for _ in range(updates):
        start = time.process_time()
        loop.update()
        times.append(time.process_time() - start)
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(3):
            loop.update()
    gemm = sum(e.self_cpu_time_total for e in prof.key_averages() if e.key in GEMMS) / 3e6
    return sorted(times)[len(times) // 2], gemm


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="state")
    parser.add_argument("--obs", default="state", choices=("state", "pixels"))
    parser.add_argument("--updates", type=int, default=6, help="timed updates per variant (median)")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    rows = {mode: measure(args.preset, args.obs, mode, args.updates) for mode in ("off", "on")}
    (eager, eager_gemm), (comp, comp_gemm) = rows["off"], rows["on"]
    print(f"| {args.preset}, {args.obs}, {args.threads} thread(s) | eager | compiled |")
    print("|---|---|---|")
    print(f"| CPU s/update (median of {args.updates}) | {eager:.3f} | {comp:.3f} |")
    print(f"| of it in addmm / mm / bmm (profiled, 3 updates) | {eager_gemm:.3f} | {comp_gemm:.3f} |")
    print(f"| the rest | {eager - eager_gemm:.3f} | {comp - comp_gemm:.3f} |")
    bound = eager / comp_gemm
    print(f"\ncompiled speed-up: {eager / comp:.2f}x; with nothing but its GEMMs left: at most {bound:.2f}x")


if __name__ == "__main__":
    main()
