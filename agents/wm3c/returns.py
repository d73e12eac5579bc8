"""The returns of an imagined trajectory and their normalizers: TD(lambda) returns (:func:`lambda_returns`),
the scale that advantages are divided by (:class:`ReturnNormalizer`, DreamerV3's percentile range,
shared or per task) and the advantages' own mean-std normalizer (:class:`AdvantageNormalizer`)."""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["AdvantageNormalizer", "ReturnNormalizer", "lambda_returns"]


def lambda_returns(
    reward: torch.Tensor, value: torch.Tensor, cont: torch.Tensor, discount: float, lam: float
) -> torch.Tensor:
    """TD(lambda) returns along an imagined trajectory of ``H + 1`` states (time in axis 0).

    ``reward[t]`` and ``cont[t]`` are received on arriving at state ``t`` (so index 0 is unused),
    ``value[t]`` is the critic's value of state ``t``. Returns ``R[0..H-1]`` with
    ``R[t] = r[t+1] + discount * cont[t+1] * ((1 - lam) * v[t+1] + lam * R[t+1])`` and ``R[H] = v[H]``.
    """
    horizon = value.shape[0] - 1
    out = [value[-1]]
    for t in reversed(range(horizon)):
        nxt = (1.0 - lam) * value[t + 1] + lam * out[-1]
        out.append(reward[t + 1] + discount * cont[t + 1] * nxt)
    return torch.stack(out[1:][::-1], 0)


class ReturnNormalizer(nn.Module):
    """The EMA of the returns' 5th and 95th percentiles; advantages are divided by ``max(1, p95 - p5)``.

    With ``slots`` (``return_norm: per_task``) there is one such pair per task, slot ``task + 1``
    (slot 0: task -1, a run without a task table), so that each task's advantages are divided by its
    own return range; slots grow on demand (a task row added by adaptation)."""

    def __init__(self, decay: float = 0.99, low: float = 0.05, high: float = 0.95, slots: int | None = None):
        super().__init__()
        self.decay, self.low, self.high, self.per_task = decay, low, high, slots is not None
        shape = (int(slots),) if slots is not None else ()
        self.register_buffer("lo", torch.zeros(shape))
        self.register_buffer("hi", torch.zeros(shape))
        self.register_buffer("count", torch.zeros(shape, dtype=torch.long))

    def update(self, returns: torch.Tensor, task: torch.Tensor | None = None) -> torch.Tensor:
        """Update with a batch of returns ``(..., N)`` (of tasks ``task (N,)`` when per task); the scale
        ``max(1, hi - lo)``: a scalar, or per task ``(N,)``."""
        if not self.per_task:
            self._update(returns.detach().flatten().float(), ())
            return self.scale()
        if task is None:
            raise ValueError("a per-task ReturnNormalizer needs the task id of each return")
        slot = task.long() + 1
        if int(slot.min()) < 0:
            raise ValueError(f"task ids must be >= -1, got {int(task.min())}")
        self._grow(int(slot.max()) + 1)
        flat = returns.detach().float().reshape(-1, slot.shape[0])
        for s in torch.unique(slot).tolist():
            self._update(flat[:, slot == s].flatten(), s)
        return self.scale()[slot]

    def _update(self, flat: torch.Tensor, index: Any) -> None:
        q = torch.quantile(flat, torch.tensor([self.low, self.high], device=flat.device))
        if int(self.count[index]) == 0:
            self.lo[index] = q[0]
            self.hi[index] = q[1]
        else:
            self.lo[index] = self.decay * self.lo[index] + (1 - self.decay) * q[0]
            self.hi[index] = self.decay * self.hi[index] + (1 - self.decay) * q[1]
        self.count[index] += 1

    def _grow(self, slots: int) -> None:
        extra = slots - self.lo.shape[0]
        if extra > 0:
            for name in ("lo", "hi", "count"):
                old = getattr(self, name)
                setattr(self, name, torch.cat([old, old.new_zeros(extra)]))

    def scale(self) -> torch.Tensor:
        return torch.clamp(self.hi - self.lo, min=1.0)


class AdvantageNormalizer(nn.Module):
    """The debiased EMA of the advantages' mean and second moment; advantages become ``(adv - mean) / std``
    (``advantage_norm: meanstd``; dreamerv3 e3f0224 agent.py:409-410, embodied/jax/utils.py:16-91: rate
    0.01, std at least 1e-8, the EMAs divided by the EMA of ones, so the first updates are not shrunk)."""

    def __init__(self, rate: float = 0.01, limit: float = 1e-8):
        super().__init__()
        self.rate, self.limit = rate, limit
        for name in ("mean", "sqrs", "corr"):
            self.register_buffer(name, torch.zeros(()))

    def forward(self, adv: torch.Tensor) -> torch.Tensor:
        """Update the statistics with the batch ``adv`` (detached), then normalize it by them."""
        x = adv.detach().float()
        for buf, value in ((self.mean, x.mean()), (self.sqrs, x.square().mean()), (self.corr, 1.0)):
            buf.mul_(1 - self.rate).add_(self.rate * value)
        corr = 1.0 / torch.clamp(self.corr, min=self.rate)
        mean = self.mean * corr
        std = torch.sqrt(F.relu(self.sqrs * corr - mean.square())).clamp(min=self.limit)
        return (adv - mean) / std
