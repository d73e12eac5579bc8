"""The two kernel choices of the WM3C world model, measured at its shapes (CPU ms / us per call, one thread).

1. Grouped layers: one block-diagonal ``(G*in, G*out)`` matmul against one batched matmul over the
   groups (``torch.bmm``), forward only; ``networks.BATCHED_MIN`` is the crossover chosen from it.
2. Sampling ``N`` categoricals of ``K`` classes: ``torch.multinomial``, inverse CDF (what
   ``WorldModel._sample`` uses) and Gumbel-max.

    python benchmarks/latent_kernels.py
Results: benchmarks/README.md ("Grouped layers: block-diagonal or batched", "Sampling the categorical latents").
"""

# ruff: noqa: B023  (each lambda is timed at once, inside its own loop iteration)
from __future__ import annotations

import time

import torch


def per_call(f, n: int = 200) -> float:
    f()
    start = time.process_time()
    for _ in range(n):
        f()
    return (time.process_time() - start) / n


def main() -> None:
    torch.set_num_threads(1)
    print("| rows N | per-group weight | block-diagonal ms | batched ms | batched / block |")
    print("|---|---|---|---|---|")
    for n in (16, 512):
        for g, i, o in ((3, 32, 64), (2, 32, 48), (2, 64, 128), (3, 96, 96), (2, 512, 768)):
            x, w = torch.randn(n, g * i), torch.randn(g, i, o) * 0.01
            block, xs = torch.block_diag(*w), x.reshape(n, g, i)
            a = per_call(lambda: x @ block)
            b = per_call(lambda: torch.bmm(xs.transpose(0, 1), w).transpose(0, 1).reshape(n, -1))
            print(f"| {n} | {g} x ({i} x {o}) | {a * 1e3:.4f} | {b * 1e3:.4f} | {b / a:.2f} |")
    print("\n| N x K | multinomial us | inverse-CDF us | Gumbel-max us |")
    print("|---|---|---|---|")
    for n, k in ((768, 8), (1536, 16), (256, 16), (8192, 16), (1600, 32)):
        p = torch.softmax(torch.randn(n, k), -1)
        a = per_call(lambda: torch.multinomial(p, 1))
        b = per_call(lambda: (p.cumsum(-1) <= torch.rand(n, 1)).sum(-1).clamp_(max=k - 1))
        c = per_call(lambda: (p.log() - torch.empty_like(p).exponential_().log()).argmax(-1))
        print(f"| {n:,} x {k} | {a * 1e6:.0f} | {b * 1e6:.0f} | {c * 1e6:.0f} |")


if __name__ == "__main__":
    main()
