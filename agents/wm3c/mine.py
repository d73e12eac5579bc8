"""Mutual-information neural estimators (MINE, Belghazi et al. 2018) for WM3C's MI constraints.

For each component ``i`` of ``m``, the paper maximizes ``I(l_i; c_i,t, s_{t-1}, a_{t-1})`` and
minimizes ``sum_{j != i} I(l_i; c_j,t, l_j, s_{t-1}, a_{t-1})``. That is ``m`` "max" and
``m (m - 1)`` "min" estimators; all ``m^2`` statistics networks ``T(l_i, x)`` are one grouped MLP
(group ``g = i * m + k`` pairs token ``l_i`` with component ``c_k``; ``k == i`` is a max
estimator and carries no ``l_k``), evaluated at once.

Each estimate is the Donsker-Varadhan bound ``E_joint[T] - log E_marginal[exp T]``, the marginal
drawn by shuffling ``l_i`` across the batch. The estimators are trained on detached latents to
maximize the bound, with the moving-average bias correction of MINE: the gradient of the log term
uses ``E[exp T] / ma`` with ``ma`` a running mean of ``E[exp T]``. The world model then uses the
estimators with their parameters held fixed.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn
from torch.func import functional_call

from agents.wm3c.networks import GroupDense, GroupLayerNorm, GroupLinear


class MINEGroup(nn.Module):
    """``G`` statistics networks ``T_g(label_g, x_g, shared)``, one hidden layer wide ``hidden`` more.

    ``label`` ``(N, G, dl)`` is what the marginal shuffles (the token ``l_i``), ``x`` ``(N, G, dx)``
    the group's own inputs (``c_k``, ``l_k``), ``shared`` ``(N, r)`` the inputs every group sees
    (``s_{t-1}``, ``a_{t-1}``). The first layer is split by input so that the parts common to the
    joint and the marginal (everything but the label) are computed once.
    """

    def __init__(
        self,
        groups: int,
        label_dim: int,
        x_dim: int,
        shared_dim: int,
        hidden: int,
        *,
        ma_rate: float = 0.01,
        x_mask: torch.Tensor | None = None,
        shared_mask: torch.Tensor | None = None,
    ):
        super().__init__()
        self.groups, self.hidden = groups, hidden
        self.w_label = GroupLinear(groups, label_dim, hidden, bias=False)
        self.w_x = GroupLinear(groups, x_dim, hidden)
        self.w_shared = nn.Linear(shared_dim, groups * hidden, bias=False) if shared_dim else None
        # optional 0/1 masks of what each group reads: ``x_mask`` (G, x_dim) of its own inputs,
        # ``shared_mask`` (G, shared_dim) of the shared ones (a group never sees a masked input);
        # built from the config, so not saved with the parameters
        for name, mask, dim in (("x_mask", x_mask, x_dim), ("shared_mask", shared_mask, shared_dim)):
            if mask is not None and tuple(mask.shape) != (groups, dim):
                raise ValueError(f"{name} must have shape {(groups, dim)}, got {tuple(mask.shape)}")
            self.register_buffer(name, None if mask is None else mask.float(), persistent=False)
        self.norm = GroupLayerNorm(groups, hidden)
        self.mid = GroupDense(groups, hidden, hidden)
        self.out = GroupLinear(groups, hidden, 1)
        self.ma_rate = ma_rate
        self.register_buffer("ma_exp", torch.ones(groups))
        self.register_buffer("ma_started", torch.zeros((), dtype=torch.bool))

    def forward(
        self, label: torch.Tensor, x: torch.Tensor, shared: torch.Tensor, perm: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``T`` on joint samples and on marginal samples (``label`` permuted by ``perm``): two ``(N, G)``."""
        n = x.shape[0]
        if self.x_mask is not None:
            x = x * self.x_mask
        base = self.w_x(x)
        if self.w_shared is not None:
            if self.shared_mask is None:
                base = base + self.w_shared(shared).reshape(n, self.groups, self.hidden)
            else:  # each group's weights with its masked inputs' columns zeroed
                weight = self.w_shared.weight.reshape(self.groups, self.hidden, -1) * self.shared_mask.unsqueeze(1)
                base = base + torch.einsum("nr,ghr->ngh", shared, weight)
        lab = self.w_label(label)
        outs = []
        for pre in (base + lab, base + lab[perm]):
            outs.append(self.out(self.mid(F.silu(self.norm(pre)))).squeeze(-1))
        return outs[0], outs[1]

    @staticmethod
    def dv_bound(t_joint: torch.Tensor, t_marg: torch.Tensor) -> torch.Tensor:
        """Donsker-Varadhan estimate per group: ``mean T_joint - log mean exp T_marg`` over the batch axis 0."""
        n = t_marg.shape[0]
        return t_joint.mean(0) - (torch.logsumexp(t_marg, 0) - math.log(n))

    def estimator_loss(self, *inputs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The MINE training loss (moving-average corrected, summed over groups) and the DV estimates.

        ``inputs``: ``(label, x, shared, perm)`` as for :meth:`forward`, detached by the caller.
        """
        t_joint, t_marg = self(*inputs)
        mean_exp = torch.exp(t_marg.clamp(max=30.0)).mean(0)
        with torch.no_grad():
            if not bool(self.ma_started):
                self.ma_exp.copy_(mean_exp.detach())
                self.ma_started.fill_(True)
            else:
                self.ma_exp.mul_(1 - self.ma_rate).add_(self.ma_rate * mean_exp.detach())
        # gradient of log E[e^T] approximated by grad E[e^T] / ma (the bias-corrected MINE gradient)
        loss = -(t_joint.mean(0) - mean_exp / self.ma_exp.clamp(min=1e-6)).sum()
        return loss, self.dv_bound(t_joint, t_marg).detach()

    def frozen_bound(self, *inputs: torch.Tensor) -> torch.Tensor:
        """DV estimates per group with the estimator's parameters held fixed (gradients reach the inputs only)."""
        params = {k: v.detach() for k, v in self.named_parameters()}
        buffers = dict(self.named_buffers())
        t_joint, t_marg = functional_call(self, (params, buffers), inputs)
        return self.dv_bound(t_joint, t_marg)


def build_inputs(
    token_onehot: torch.Tensor, comp: torch.Tensor, prev: torch.Tensor, action: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(label, x, shared)`` of the ``m^2`` estimators of the WM3C constraints.

    Args:
        token_onehot: ``(N, m, V)`` one-hot token values (``V`` the largest vocabulary).
        comp: ``(N, m, d)`` component features ``c_k,t``.
        prev: ``(N, p)`` features of ``s_{t-1}`` (stop-gradient applied by the caller).
        action: ``(N, A)`` the action ``a_{t-1}``.

    Group ``g = i * m + k``: label ``l_i``; own inputs ``[c_k, l_k]`` (``l_k`` zeros when ``k == i``,
    the max estimator); shared ``[s_{t-1}, a_{t-1}]``.
    """
    n, m, v = token_onehot.shape
    eye = torch.eye(m, device=comp.device, dtype=torch.bool)
    label = token_onehot.unsqueeze(2).expand(n, m, m, v).reshape(n, m * m, v)  # [i, k] -> l_i
    lk = token_onehot.unsqueeze(1).expand(n, m, m, v) * (~eye).unsqueeze(-1)  # l_k, zero on the diagonal
    ck = comp.unsqueeze(1).expand(n, m, m, comp.shape[-1])
    x = torch.cat([ck, lk], -1).reshape(n, m * m, -1)
    return label, x, torch.cat([prev, action], -1)


def mi_objective(bounds: torch.Tensor, m: int, maximize: bool, minimize: bool) -> tuple[torch.Tensor, torch.Tensor]:
    """The paper's ``l_mi = -sum_i (I_max_i - sum_{j != i} I_min_ij)`` with the two switches, and I_max, I_min sums."""
    grid = bounds.reshape(m, m)
    eye = torch.eye(m, device=bounds.device, dtype=torch.bool)
    i_max, i_min = grid[eye].sum(), grid[~eye].sum()
    loss = torch.zeros((), device=bounds.device)
    if maximize:
        loss = loss - i_max
    if minimize:
        loss = loss + i_min
    return loss, torch.stack([i_max, i_min])


def token_onehot(token_ids: torch.Tensor, vocab: int) -> torch.Tensor:
    """``(..., m)`` ints to ``(..., m, vocab)`` floats."""
    return F.one_hot(token_ids.long(), vocab).float()
