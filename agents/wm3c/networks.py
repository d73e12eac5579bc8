"""Building blocks: symlog, grouped (per-component) layers, MLPs, DreamerV3's CNN, two-hot heads.

Components are batched, never looped over: a *grouped* layer holds one weight per group
(``(G, in, out)``) and maps ``(..., G, in)`` to ``(..., G, out)`` in one ``einsum``, so the
factorized latent of ``m`` components costs about what one latent of the same total size does.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn


def symlog(x: torch.Tensor) -> torch.Tensor:
    """``sign(x) * log(1 + |x|)``: compresses large magnitudes, identity near 0."""
    return torch.sign(x) * torch.log1p(torch.abs(x))


def symexp(x: torch.Tensor) -> torch.Tensor:
    """The inverse of :func:`symlog`."""
    return torch.sign(x) * torch.expm1(torch.abs(x))


#: per-group weights from which :meth:`GroupLinear.block` keeps the groups apart (a batched matmul)
#: rather than building the block-diagonal matrix; the crossover measured on this CPU
#: (benchmarks/README.md, "Grouped layers: block-diagonal or batched")
BATCHED_MIN = 8192


class GroupLinear(nn.Module):
    """``G`` independent linear maps applied at once: ``(..., G, in) -> (..., G, out)``."""

    def __init__(self, groups: int, in_dim: int, out_dim: int, bias: bool = True, zero_init: bool = False):
        super().__init__()
        self.groups, self.in_dim, self.out_dim = groups, in_dim, out_dim
        self.weight = nn.Parameter(torch.empty(groups, in_dim, out_dim))
        self.bias = nn.Parameter(torch.zeros(groups, out_dim)) if bias else None
        if zero_init:
            nn.init.zeros_(self.weight)
        else:
            bound = 1.0 / math.sqrt(in_dim)
            nn.init.uniform_(self.weight, -bound, bound)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = torch.einsum("...gi,gio->...go", x, self.weight)
        return out + self.bias if self.bias is not None else out

    def block(self) -> torch.Tensor:
        """The ``G`` maps in the form :meth:`flat` applies them to flat inputs, built once per sequence.

        Inside a recurrent loop the per-step cost is the kernels': small maps (fewer than
        :data:`BATCHED_MIN` weights per group) run fastest on CPU as one block-diagonal
        ``(G * in, G * out)`` matmul (one kernel instead of a batched one); larger maps as one
        batched matmul over the groups (``(G, in, out)`` as is), since the block-diagonal form
        multiplies the ``G * (G - 1)`` zero blocks too (benchmarks/README.md, "Grouped layers").
        """
        if self.groups == 1:
            return self.weight[0]
        if self.in_dim * self.out_dim >= BATCHED_MIN:
            return self.weight
        return torch.block_diag(*self.weight)

    def flat(self, x: torch.Tensor, block: torch.Tensor) -> torch.Tensor:
        """``(..., G * in) -> (..., G * out)`` with the weights of :meth:`block`."""
        if block.dim() == 3:  # (G, in, out): a batched matmul over the groups
            lead = x.shape[:-1]
            grouped = x.reshape(-1, self.groups, self.in_dim).transpose(0, 1)  # (G, N, in)
            out = torch.bmm(grouped, block).transpose(0, 1).reshape(*lead, self.groups * self.out_dim)
        else:
            out = x @ block
        return out + self.bias.reshape(-1) if self.bias is not None else out


class GroupLayerNorm(nn.Module):
    """LayerNorm over the last axis with one affine per group: ``(..., G, d)``."""

    def __init__(self, groups: int, dim: int, eps: float = 1e-3):
        super().__init__()
        self.weight = nn.Parameter(torch.ones(groups, dim))
        self.bias = nn.Parameter(torch.zeros(groups, dim))
        self.eps = eps

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.layer_norm(x, x.shape[-1:], eps=self.eps) * self.weight + self.bias


class GroupDense(nn.Module):
    """Grouped linear, LayerNorm, SiLU (DreamerV3's hidden layer), per group."""

    def __init__(self, groups: int, in_dim: int, out_dim: int):
        super().__init__()
        self.linear = GroupLinear(groups, in_dim, out_dim, bias=False)
        self.norm = GroupLayerNorm(groups, out_dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.silu(self.norm(self.linear(x)))


def mlp(in_dim: int, units: int, layers: int, out_dim: int | None = None, zero_out: bool = False) -> nn.Sequential:
    """``layers`` x (Linear, LayerNorm, SiLU), then an optional output Linear (zero-initialized on request)."""
    mods: list[nn.Module] = []
    dim = in_dim
    for _ in range(layers):
        mods += [nn.Linear(dim, units), nn.LayerNorm(units, eps=1e-3), nn.SiLU()]
        dim = units
    if out_dim is not None:
        out = nn.Linear(dim, out_dim)
        if zero_out:
            nn.init.zeros_(out.weight)
            nn.init.zeros_(out.bias)
        mods.append(out)
    return nn.Sequential(*mods)


# ------------------------------------------------------------------------------------ encoders / decoders
def _observation_space(obs: torch.Tensor, use_symlog: bool) -> torch.Tensor:
    """What the vector encoder reads and the decoder predicts: ``symlog(obs)``, or ``obs`` itself."""
    return symlog(obs) if use_symlog else obs


class VectorEncoder(nn.Module):
    """MLP on symlog inputs (DreamerV3's vector encoder); ``symlog=False`` feeds the observation as is."""

    def __init__(self, obs_dim: int, units: int, layers: int, symlog: bool = True):
        super().__init__()
        self.net = mlp(obs_dim, units, layers)
        self.out_dim = units
        self.symlog = symlog

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(_observation_space(obs, self.symlog))


class VectorDecoder(nn.Module):
    """MLP predicting ``symlog(obs)``; the loss is the squared error summed over dims (symlog MSE).

    ``symlog=False``: it predicts ``obs`` itself, with the plain squared error.
    """

    def __init__(self, in_dim: int, obs_dim: int, units: int, layers: int, symlog: bool = True):
        super().__init__()
        self.net = mlp(in_dim, units, layers, obs_dim)
        self.symlog = symlog

    def forward(self, feat: torch.Tensor) -> torch.Tensor:
        return self.net(feat)

    def loss(self, pred: torch.Tensor, obs: torch.Tensor) -> torch.Tensor:
        return ((pred - _observation_space(obs, self.symlog)) ** 2).sum(-1)

    def decode(self, pred: torch.Tensor) -> torch.Tensor:
        return symexp(pred) if self.symlog else pred


class _ChannelNorm(nn.Module):
    """LayerNorm over channels of an NCHW map (DreamerV3 normalizes CNN features per pixel)."""

    def __init__(self, channels: int):
        super().__init__()
        self.norm = nn.LayerNorm(channels, eps=1e-3)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.norm(x.permute(0, 2, 3, 1)).permute(0, 3, 1, 2)


class ImageEncoder(nn.Module):
    """DreamerV3's CNN: stride-2 4x4 convolutions, channels ``depth * (1, 2, 4, ...)`` down to 4x4."""

    def __init__(self, image_size: int, depth: int, channels: int = 3):
        super().__init__()
        mods: list[nn.Module] = []
        size, in_ch, mult = image_size, channels, 1
        while size > 4:
            out_ch = depth * mult
            mods += [nn.Conv2d(in_ch, out_ch, 4, 2, 1, bias=False), _ChannelNorm(out_ch), nn.SiLU()]
            in_ch, size, mult = out_ch, size // 2, mult * 2
        self.net = nn.Sequential(*mods)
        self.out_dim = in_ch * 4 * 4

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """``obs``: ``(..., H, W, C)`` uint8 or float in [0, 255]."""
        lead = obs.shape[:-3]
        x = obs.reshape(-1, *obs.shape[-3:]).permute(0, 3, 1, 2).float() / 255.0 - 0.5
        return self.net(x).reshape(*lead, -1)


class ImageDecoder(nn.Module):
    """The transposed mirror of :class:`ImageEncoder`; predicts pixels in [-0.5, 0.5], MSE summed."""

    def __init__(self, in_dim: int, image_size: int, depth: int, channels: int = 3):
        super().__init__()
        n_layers = int(math.log2(image_size // 4))
        top = depth * 2 ** (n_layers - 1)
        self.top = top
        self.linear = nn.Linear(in_dim, top * 16)
        mods: list[nn.Module] = []
        ch = top
        for i in range(n_layers):
            last = i == n_layers - 1
            out_ch = channels if last else ch // 2
            mods.append(nn.ConvTranspose2d(ch, out_ch, 4, 2, 1, bias=last))
            if not last:
                mods += [_ChannelNorm(out_ch), nn.SiLU()]
            ch = out_ch
        self.net = nn.Sequential(*mods)

    def forward(self, feat: torch.Tensor) -> torch.Tensor:
        lead = feat.shape[:-1]
        x = self.linear(feat.reshape(-1, feat.shape[-1])).reshape(-1, self.top, 4, 4)
        return self.net(x).permute(0, 2, 3, 1).reshape(*lead, *self.net_shape(x))

    def net_shape(self, x: torch.Tensor) -> tuple[int, int, int]:
        size = 4 * 2 ** sum(isinstance(m, nn.ConvTranspose2d) for m in self.net)
        return size, size, self.net[-1].out_channels

    def loss(self, pred: torch.Tensor, obs: torch.Tensor) -> torch.Tensor:
        target = obs.float() / 255.0 - 0.5
        return ((pred - target) ** 2).sum((-3, -2, -1))

    def decode(self, pred: torch.Tensor) -> torch.Tensor:
        return ((pred + 0.5).clamp(0, 1) * 255).to(torch.uint8)


# ------------------------------------------------------------------------------------ heads
class TwoHotHead(nn.Module):
    """Reward head: logits over ``bins`` equally spaced in symlog space on [-20, 20]; mean = symexp(E[bin]).

    The loss is the cross-entropy against the two-hot encoding of ``symlog(target)``; the output
    layer starts at zero (DreamerV3), so the first predictions are 0.
    """

    def __init__(self, in_dim: int, units: int, layers: int, bins: int = 255):
        super().__init__()
        self.net = mlp(in_dim, units, layers, bins, zero_out=True)
        self.register_buffer("bins", torch.linspace(-20.0, 20.0, bins))

    def forward(self, feat: torch.Tensor) -> torch.Tensor:
        return self.net(feat)

    def mean(self, logits: torch.Tensor) -> torch.Tensor:
        return symexp((logits.softmax(-1) * self.bins).sum(-1))

    def two_hot(self, target: torch.Tensor) -> torch.Tensor:
        x = symlog(target).clamp(self.bins[0], self.bins[-1])
        below = (torch.searchsorted(self.bins, x.contiguous(), right=True) - 1).clamp(0, len(self.bins) - 2)
        lo, hi = self.bins[below], self.bins[below + 1]
        w_hi = ((x - lo) / (hi - lo)).clamp(0, 1)
        out = torch.zeros(*x.shape, len(self.bins), device=x.device)
        out.scatter_(-1, below.unsqueeze(-1), (1 - w_hi).unsqueeze(-1))
        out.scatter_add_(-1, (below + 1).unsqueeze(-1), w_hi.unsqueeze(-1))
        return out

    def loss(self, logits: torch.Tensor, target: torch.Tensor, *more: tuple[float, torch.Tensor]) -> torch.Tensor:
        """The cross-entropy of ``logits`` against ``two_hot(target)``; each of ``more``, a pair
        ``(weight, target)``, adds ``weight`` times its own, with one log-softmax for all."""
        encoded = self.two_hot(target)
        for weight, other in more:
            encoded = encoded + weight * self.two_hot(other)
        return -(encoded * logits.log_softmax(-1)).sum(-1)


class BernoulliHead(nn.Module):
    """Continuation head: the logit of ``P(episode continues)``; loss is the Bernoulli NLL."""

    def __init__(self, in_dim: int, units: int, layers: int):
        super().__init__()
        self.net = mlp(in_dim, units, layers, 1)

    def forward(self, feat: torch.Tensor) -> torch.Tensor:
        return self.net(feat).squeeze(-1)

    def loss(self, logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        return F.binary_cross_entropy_with_logits(logits, target.float(), reduction="none")
