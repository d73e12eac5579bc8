"""Gated sparsity masks on the decoders' inputs, their adaptive L1 penalty, and the cosine schedule.

The mask of the paper (appendix "Model Details", after Rajamanoharan et al. 2024) acts on the
deterministic part ``x`` of the latent only::

    m * x = 1[(|x| + b_gate) > 0] * (exp(r_mag) * x + b_mag)

The Heaviside gate has no gradient, so the gate gets a straight-through one: the forward pass
uses the hard 0/1 gate, the backward pass the gradient of ``sigmoid(|x| + b_gate)``.

**Sparsity ratio** (what the threshold is compared with): the fraction of gate entries that are
closed, ``mean over batch, time and units of 1[(|x| + b_gate) <= 0]``, measured on the batch being
trained. The L1 penalty ``L1(m) = mean over samples of sum_units ReLU(|x| + b_gate) / units`` is
added only while that ratio is below the current threshold; the threshold rises from 0 to
``sparsity_rate`` along :func:`cosine_schedule` over ``sparsity_warmup`` updates.

**Where the gates start and how fast they move** (``sparsity.gate_init``, ``sparsity.gate_lr``;
the paper gives neither). A gate entry is closed where ``b_gate < -|x|``, and ``x``, a GRU state, is
small. Adam moves a parameter by about its learning rate per update at most, so a gate started at
1.0 and trained at the model's lr has to travel more than 1 before any entry closes. So:

- ``gate_init = 0``: every gate starts open at the edge (``|x| + 0 > 0``), so entries close as soon
  as ``b_gate < 0``, smallest ``|x|`` first;
- ``b_gate`` is an Adam parameter group of its own at ``gate_lr = 1e-3``
  (:meth:`agents.wm3c.world_model.WorldModel.make_optimizers`), so the gates, not a shrinking
  ``|h|``, carry the sparsity whatever the model's lr.

Every preset sets 0.0 and 1e-3; the dataclass defaults (1.0, ``None``: the model's lr) are the
behaviour without the keys (:data:`agents.wm3c.config.ADDED_KEYS`). Checked by
``tests/agents/wm3c/test_wm3c_masks.py``; the measurements behind these values:
``docs/notebook/2026-12-23-mask-gates.md``.
"""

from __future__ import annotations

import math

import torch
from torch import nn


def cosine_schedule(step: float, duration: float, start: float, end: float) -> float:
    """The paper's cosine annealing from ``start`` (step 0) to ``end`` (step >= ``duration``).

    ``scale(t) = v_start + (v_end - v_start)(1 - cos(pi t)) / 2`` when rising, and
    ``v_end + (v_start - v_end)(1 + cos(pi t)) / 2`` when falling, with ``t = step / duration``
    clipped to [0, 1]; the two forms are the same curve. ``duration`` 0 gives ``end`` at once.
    """
    t = 1.0 if duration <= 0 else min(max(step / duration, 0.0), 1.0)
    if end > start:
        return start + 0.5 * (end - start) * (1.0 - math.cos(math.pi * t))
    return end + 0.5 * (start - end) * (1.0 + math.cos(math.pi * t))


class _StraightThroughGate(torch.autograd.Function):
    @staticmethod
    def forward(ctx, pre: torch.Tensor) -> torch.Tensor:
        ctx.save_for_backward(pre)
        return (pre > 0).to(pre.dtype)

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> torch.Tensor:
        (pre,) = ctx.saved_tensors
        s = torch.sigmoid(pre)
        return grad * s * (1 - s)


class GatedMask(nn.Module):
    """One learnable gated mask over ``dim`` units (``b_gate``, ``r_mag``, ``b_mag``); ``gate_init``:
    every ``b_gate`` at the start (the config's ``sparsity.gate_init``; 1.0, the older behaviour, by default)."""

    def __init__(self, dim: int, gate_init: float = 1.0):
        super().__init__()
        self.b_gate = nn.Parameter(torch.full((dim,), float(gate_init)))
        self.r_mag = nn.Parameter(torch.zeros(dim))
        self.b_mag = nn.Parameter(torch.zeros(dim))

    def pre_gate(self, x: torch.Tensor) -> torch.Tensor:
        """``m_gate(x) = |x| + b_gate``."""
        return x.abs() + self.b_gate

    def apply(self, x: torch.Tensor) -> torch.Tensor:
        """The masked ``x`` alone (acting and imagination: no penalty terms to compute)."""
        gate = _StraightThroughGate.apply(self.pre_gate(x))
        return gate * (torch.exp(self.r_mag) * x + self.b_mag)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The masked ``x``, its L1 term (a scalar) and its sparsity ratio (a scalar, no gradient)."""
        pre = self.pre_gate(x)
        gate = _StraightThroughGate.apply(pre)
        out = gate * (torch.exp(self.r_mag) * x + self.b_mag)
        l1 = torch.relu(pre).mean()
        ratio = (pre <= 0).float().mean().detach()
        return out, l1, ratio


def sparsity_penalty(l1: torch.Tensor, ratio: float | torch.Tensor, threshold: float) -> torch.Tensor:
    """``L1(m) * 1[ratio(m) < threshold]``: the adaptive L1 term of the paper."""
    return l1 * float(float(ratio) < threshold)
