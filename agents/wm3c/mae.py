"""WM3C's MAE visual module: a masked autoencoder decoupled from the dynamics, and the two small ViTs
through which the world model reads it (``model.encoder: mae``).

The design is Masked World Models' (Seo et al., 2023; reference code younggyoseo/MWM at 8394788,
cited below as ``mae.py`` = ``mwm/common/mae.py``, ``agent.py`` = ``mwm/agent.py``), with the
sizes of WM3C's table "MAE and ViT hyperparameters":

- :class:`MaskedAutoencoder` learns by itself to reconstruct frames from a random quarter of their
  patches (mask ratio 0.75): a ViT encoder over the kept patch tokens and a class token, a ViT
  decoder that fills in mask tokens (and, ``reward``, a reward token) and predicts every patch's
  pixels; the loss is the squared error on the hidden patches (``loss_patches``). Its own optimizer
  trains it (agent.py:138-146); nothing of the world model's loss reaches it.
- The world model reads the MAE's features of the *unmasked* frame, detached (agent.py:155-162):
  :class:`FeatureEncoder`, a small ViT, embeds them and its mean over tokens is the observation
  embedding ``x_t`` (agent.py:164-168); :class:`FeatureDecoder`, a small ViT from the latent's
  features, predicts them back, the observation term of ``l_rep`` (agent.py:191-199).

Every block is PyTorch's ``nn.TransformerEncoderLayer`` (pre-norm, GELU, MLP ratio 4, LayerNorm eps
1e-6, no dropout: the timm ViT block MWM uses, mae.py:158-171); position embeddings are the fixed 2-D
sin-cos ones of MAE (:func:`sincos_position_embedding`).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from agents.wm3c.networks import symlog

__all__ = [
    "FeatureDecoder",
    "FeatureEncoder",
    "MaskedAutoencoder",
    "patchify",
    "random_masking",
    "sincos_position_embedding",
    "unpatchify",
]

#: ImageNet's per-channel pixel mean and std (RGB), the MAE's input normalization (agent.py:118-120)
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def sincos_position_embedding(dim: int, grid: int, extra: bool = False) -> torch.Tensor:
    """The fixed 2-D sin-cos embeddings of a ``grid x grid`` of tokens, row-major: ``(grid * grid, dim)``.

    Token ``(row, col)`` gets ``[sin(col w), cos(col w), sin(row w), cos(row w)]`` with ``w_k =
    10000^(-k / (dim / 4))``, ``k < dim / 4`` (MAE's, as MWM's ``mae_utils.py:51-112``: the first half
    encodes the column). ``extra``: one more row, the embedding of position ``(grid, grid)``, for a
    token beyond the grid (the reward token, the moved class token; mae_utils.py:58-79).
    """
    if dim % 4:
        raise ValueError(f"the 2-D sin-cos embedding needs a dim divisible by 4, got {dim}")
    omega = 1.0 / 10000 ** (torch.arange(dim // 4, dtype=torch.float64) / (dim / 4))
    rows, cols = torch.meshgrid(torch.arange(grid), torch.arange(grid), indexing="ij")
    rows, cols = rows.reshape(-1), cols.reshape(-1)
    if extra:
        rows, cols = torch.cat([rows, torch.tensor([grid])]), torch.cat([cols, torch.tensor([grid])])

    def one_d(pos: torch.Tensor) -> torch.Tensor:
        angle = pos.double()[:, None] * omega[None]
        return torch.cat([angle.sin(), angle.cos()], 1)

    return torch.cat([one_d(cols), one_d(rows)], 1).float()


def patchify(images: torch.Tensor, patch: int) -> torch.Tensor:
    """``(N, H, W, C)`` to ``(N, L, patch * patch * C)``: patches row-major, each flattened ``(p, q, c)``."""
    n, h, w, c = images.shape
    x = images.reshape(n, h // patch, patch, w // patch, patch, c).permute(0, 1, 3, 2, 4, 5)
    return x.reshape(n, (h // patch) * (w // patch), patch * patch * c)


def unpatchify(patches: torch.Tensor, patch: int, channels: int) -> torch.Tensor:
    """The inverse of :func:`patchify` for a square grid: ``(N, L, p * p * C)`` to ``(N, H, W, C)``."""
    n, length, _ = patches.shape
    g = int(round(math.sqrt(length)))
    x = patches.reshape(n, g, g, patch, patch, channels).permute(0, 1, 3, 2, 4, 5)
    return x.reshape(n, g * patch, g * patch, channels)


def random_masking(n: int, length: int, ratio: float, device=None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """A random subset of ``int(length * (1 - ratio))`` patches per sample, different per sample.

    Returns ``(keep, mask, restore)``: ``keep (n, kept)`` the kept patches' indices (in random order),
    ``mask (n, length)`` 1 where a patch is hidden, 0 where kept, and ``restore (n, length)`` the
    permutation that puts ``[kept tokens, mask tokens]`` back in patch order (mae.py:80-115, one frame
    per draw: MWM's MAE update masks frames independently, agent.py:225).
    """
    kept = int(length * (1 - ratio))
    noise = torch.rand(n, length, device=device)
    shuffle = noise.argsort(1)
    restore = shuffle.argsort(1)
    mask = torch.ones(n, length, device=device)
    mask[:, :kept] = 0.0
    return shuffle[:, :kept], mask.gather(1, restore), restore


def _blocks(dim: int, heads: int, depth: int) -> nn.Module:
    """``depth`` pre-norm ViT blocks (MLP ratio 4, GELU, LayerNorm eps 1e-6, no dropout) and a final norm."""
    layer = nn.TransformerEncoderLayer(
        dim, heads, 4 * dim, dropout=0.0, activation="gelu", layer_norm_eps=1e-6, batch_first=True, norm_first=True
    )
    # enable_nested_tensor: off, the fast path's nested tensors need no padding mask and give no speed here
    encoder = nn.TransformerEncoder(layer, depth, enable_nested_tensor=False) if depth else nn.Identity()
    return nn.Sequential(encoder, nn.LayerNorm(dim, eps=1e-6))


class MaskedAutoencoder(nn.Module):
    """MAE on ``(H, H, C)`` frames: patch tokens, a class token, ViT encoder and decoder (mae.py:16-352).

    :meth:`features` gives the encoder's tokens of whole frames (no masking), what the world model
    reads; :meth:`loss` trains it on masked frames; :meth:`render` turns features (or predicted
    features) back into images through the decoder.
    """

    def __init__(
        self,
        image_size: int,
        channels: int,
        *,
        patch: int,
        dim: int,
        depth: int,
        heads: int,
        decoder_dim: int,
        decoder_depth: int,
        decoder_heads: int,
        mask_ratio: float,
        early_conv: bool = True,
        reward: bool = True,
        loss_patches: str = "masked",
        pixel_norm: str = "imagenet",
    ):
        super().__init__()
        if loss_patches not in ("masked", "all"):
            raise ValueError(f"loss_patches must be 'masked' or 'all', got {loss_patches!r}")
        if pixel_norm not in ("imagenet", "centered"):
            raise ValueError(f"pixel_norm must be 'imagenet' or 'centered', got {pixel_norm!r}")
        self.patch, self.channels, self.dim = patch, channels, dim
        self.grid = image_size // patch
        self.length = self.grid**2
        self.mask_ratio, self.reward, self.loss_patches = mask_ratio, reward, loss_patches
        if early_conv:  # stride-2 4x4 convolutions with ReLU down to the grid, then a 1x1 (mae.py:122-135)
            layers, in_ch, n = [], channels, int(math.log2(patch))
            for i in range(n):
                out_ch = dim // 2 ** (n - i)
                layers += [nn.Conv2d(in_ch, out_ch, 4, 2, 1), nn.ReLU()]
                in_ch = out_ch
            self.patch_embed = nn.Sequential(*layers, nn.Conv2d(in_ch, dim, 1))
        else:  # one linear map per patch (timm's PatchEmbeddings, mae.py:137-143)
            self.patch_embed = nn.Sequential(nn.Conv2d(channels, dim, patch, patch))
        self.cls_token = nn.Parameter(torch.randn(1, 1, dim) * 0.02)  # mae_utils.py:18-23
        self.register_buffer("pos_embed", sincos_position_embedding(dim, self.grid)[None], persistent=False)
        self.encoder = _blocks(dim, heads, depth)
        self.decoder_embed = nn.Linear(dim, decoder_dim)
        self.mask_token = nn.Parameter(torch.randn(1, 1, decoder_dim) * 0.02)  # mae_utils.py:40-45
        # decoder positions: the class token's zeros, the grid, and the reward token's (grid, grid)
        dec_pos = sincos_position_embedding(decoder_dim, self.grid, extra=reward)
        dec_pos = torch.cat([torch.zeros(1, decoder_dim), dec_pos], 0)
        self.register_buffer("decoder_pos_embed", dec_pos[None], persistent=False)
        self.decoder = _blocks(decoder_dim, decoder_heads, decoder_depth)
        self.decoder_pred = nn.Linear(decoder_dim, patch * patch * channels)
        self.reward_pred = nn.Linear(decoder_dim, 1) if reward else None
        if pixel_norm == "imagenet":
            mean, std = torch.tensor(IMAGENET_MEAN[:channels]), torch.tensor(IMAGENET_STD[:channels])
        else:
            mean, std = torch.full((channels,), 0.5), torch.ones(channels)
        self.register_buffer("pixel_mean", mean, persistent=False)
        self.register_buffer("pixel_std", std, persistent=False)

    # ------------------------------------------------------------------ pixels
    def normalize(self, obs: torch.Tensor) -> torch.Tensor:
        """uint8 (or float in [0, 255]) frames ``(N, H, W, C)`` to the MAE's input and target scale."""
        return (obs.float() / 255.0 - self.pixel_mean) / self.pixel_std

    def denormalize(self, x: torch.Tensor) -> torch.Tensor:
        """The inverse of :meth:`normalize`, as uint8 frames."""
        return ((x * self.pixel_std + self.pixel_mean).clamp(0, 1) * 255).round().to(torch.uint8)

    # ------------------------------------------------------------------ encoder
    def tokens(self, x: torch.Tensor) -> torch.Tensor:
        """Normalized frames ``(N, H, W, C)`` to patch tokens with their positions ``(N, L, dim)``."""
        emb = self.patch_embed(x.permute(0, 3, 1, 2))  # (N, dim, grid, grid)
        return emb.flatten(2).transpose(1, 2) + self.pos_embed

    def encode(self, tokens: torch.Tensor) -> torch.Tensor:
        """Patch tokens ``(N, K, dim)`` (all, or the kept ones) with the class token first, through the ViT."""
        cls = self.cls_token.expand(tokens.shape[0], -1, -1)  # its position embedding is zero (mae.py:152-153)
        return self.encoder(torch.cat([cls, tokens], 1))

    def features(self, obs: torch.Tensor) -> torch.Tensor:
        """The encoder's tokens of whole frames ``(..., H, W, C)``: ``(..., 1 + L, dim)``, class token first."""
        lead = obs.shape[:-3]
        x = self.normalize(obs.reshape(-1, *obs.shape[-3:]))
        return self.encode(self.tokens(x)).reshape(*lead, 1 + self.length, self.dim)

    # ------------------------------------------------------------------ decoder
    def decode(self, latent: torch.Tensor, restore: torch.Tensor | None = None):
        """Encoder tokens ``(N, 1 + K, dim)`` (class token first) to predicted patches ``(N, L, p*p*C)``
        and reward ``(N,)`` (None without the reward token). ``restore``: :func:`random_masking`'s, for
        a masked encoding (its hidden patches become mask tokens); None when all ``L`` were encoded."""
        x = self.decoder_embed(latent)
        n = x.shape[0]
        patches = x[:, 1:]
        if restore is not None:
            fill = self.mask_token.expand(n, self.length - patches.shape[1], -1)
            patches = torch.cat([patches, fill], 1).gather(1, restore.unsqueeze(-1).expand(-1, -1, x.shape[-1]))
        parts = [x[:, :1], patches]
        if self.reward_pred is not None:  # the reward token: the mask token at its own position (mae.py:274-283)
            parts.append(self.mask_token.expand(n, 1, -1))
        x = self.decoder(torch.cat(parts, 1) + self.decoder_pos_embed)
        pred = self.decoder_pred(x[:, 1 : 1 + self.length])
        reward = self.reward_pred(x[:, -1]).squeeze(-1) if self.reward_pred is not None else None
        return pred, reward

    def render(self, features: torch.Tensor) -> torch.Tensor:
        """Features ``(..., 1 + L, dim)`` (the encoder's, or the world model's prediction of them) to
        uint8 frames ``(..., H, W, C)`` through the decoder (agent.py:370-382)."""
        lead = features.shape[:-2]
        pred, _ = self.decode(features.reshape(-1, *features.shape[-2:]))
        frames = self.denormalize(unpatchify(pred, self.patch, self.channels))
        return frames.reshape(*lead, *frames.shape[1:])

    # ------------------------------------------------------------------ training
    def loss(
        self, obs: torch.Tensor, reward: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """The MAE's loss on frames ``(N, H, W, C)`` (and their rewards ``(N,)``), each frame masked at
        its own random ``mask_ratio`` of patches (agent.py:215-248).

        Reconstruction: the per-patch mean squared error of the normalized pixels, averaged over the
        hidden patches (``loss_patches: masked``) or all of them (mae.py:323-345); plus, with the
        reward token, the symlog squared error of the reward (mae.py:347-352)."""
        x = self.normalize(obs)
        pred, reward_pred, mask = self.masked_prediction(x)
        return self.reconstruction_loss(pred, x, mask, reward_pred, reward)

    def masked_prediction(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor]:
        """Normalized frames ``(N, H, W, C)``, each masked at random: the decoder's patches ``(N, L, p*p*C)``
        and reward ``(N,)`` from the encoding of the kept patches alone, and the mask ``(N, L)``."""
        tokens = self.tokens(x)
        keep, mask, restore = random_masking(x.shape[0], self.length, self.mask_ratio, x.device)
        kept = tokens.gather(1, keep.unsqueeze(-1).expand(-1, -1, self.dim))
        pred, reward_pred = self.decode(self.encode(kept), restore)
        return pred, reward_pred, mask

    def reconstruction_loss(
        self,
        pred: torch.Tensor,
        target: torch.Tensor,
        mask: torch.Tensor,
        reward_pred: torch.Tensor | None = None,
        reward: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """``pred (N, L, p*p*C)`` against normalized frames ``target (N, H, W, C)`` where ``mask (N, L)``
        is 1 on hidden patches: the total and its terms (``mae/recon``, ``mae/reward``)."""
        per_patch = ((pred - patchify(target, self.patch)) ** 2).mean(-1)  # (N, L)
        if self.loss_patches == "masked":
            recon = (per_patch * mask).sum() / mask.sum().clamp(min=1.0)
        else:
            recon = per_patch.mean()
        terms = {"mae/recon": recon}
        total = recon
        if reward_pred is not None and reward is not None:
            terms["mae/reward"] = ((reward_pred - symlog(reward.float())) ** 2).mean()
            total = total + terms["mae/reward"]
        return total, terms


class FeatureEncoder(nn.Module):
    """The world model's small ViT on the MAE's features ``(..., 1 + L, dim)``: the observation embedding.

    The class token moves last and takes the extra position ``(grid, grid)`` (agent.py:165-166,
    mae.py:376-382); a linear map to ``vit_dim``, the blocks, then the mean over the tokens
    (agent.py:167-168): ``(..., vit_dim)``."""

    def __init__(self, in_dim: int, grid: int, dim: int, depth: int, heads: int):
        super().__init__()
        self.embed = nn.Linear(in_dim, dim)
        self.register_buffer("pos_embed", sincos_position_embedding(dim, grid, extra=True)[None], persistent=False)
        self.blocks = _blocks(dim, heads, depth)
        self.out_dim = dim

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        lead = features.shape[:-2]
        x = features.reshape(-1, *features.shape[-2:])
        x = torch.cat([x[:, 1:], x[:, :1]], 1)  # the class token last
        x = self.blocks(self.embed(x) + self.pos_embed)
        return x.mean(1).reshape(*lead, -1)


class FeatureDecoder(nn.Module):
    """The world model's small ViT from the latent's features ``(..., feat)`` to the MAE's features
    ``(..., 1 + L, out_dim)`` (mae.py:411-494): the latent as one token, ``1 + L`` mask tokens at
    their positions, the blocks, a linear map to the MAE's channels; the loss is the squared error
    summed over channels, averaged over tokens (MWM's ``MSEDist(pred, 1, "sum")``, agent.py:191-199).
    """

    def __init__(self, in_dim: int, out_dim: int, grid: int, dim: int, depth: int, heads: int):
        super().__init__()
        self.length = grid * grid + 1
        self.embed = nn.Linear(in_dim, dim)
        self.mask_token = nn.Parameter(torch.randn(1, 1, dim) * 0.02)
        pos = torch.cat([torch.zeros(1, dim), sincos_position_embedding(dim, grid, extra=True)], 0)
        self.register_buffer("pos_embed", pos[None], persistent=False)
        self.blocks = _blocks(dim, heads, depth)
        self.pred = nn.Linear(dim, out_dim)

    def forward(self, feat: torch.Tensor) -> torch.Tensor:
        lead = feat.shape[:-1]
        x = self.embed(feat.reshape(-1, 1, feat.shape[-1]))
        x = torch.cat([x, self.mask_token.expand(x.shape[0], self.length, -1)], 1) + self.pos_embed
        x = self.pred(self.blocks(x)[:, 1:])  # (N, L + 1, out): the patches, then the class token
        x = torch.cat([x[:, -1:], x[:, :-1]], 1)  # the class token first, as the MAE's features
        return x.reshape(*lead, *x.shape[1:])

    def loss(self, pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """Per step: squared error summed over the channels, averaged over the tokens."""
        return ((pred - target) ** 2).sum(-1).mean(-1)
