"""MT-SAC's networks: a pixel + token and a state + token features extractor, random-shift
augmentation, and an SB3 SAC policy whose shared encoder is trained by the critic loss only (as in
SAC-AE and DrQ).

Why the critic: SB3's ``share_features_extractor=True`` trains the shared extractor through the
actor loss only, and with separate extractors each network learns its own encoder (twice the
convolutions, and an actor encoder fed by a weaker, policy-gradient signal). Pixel SAC results
(SAC-AE, DrQ, CURL) all train one encoder with the TD error and feed the actor its detached
features, which is what :class:`MTSACPolicy` does.
"""

from __future__ import annotations

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.sac.policies import Actor, MultiInputPolicy
from torch import nn
from torch.nn import functional as F


class PixelTokenExtractor(BaseFeaturesExtractor):
    """Features of ``{"pixels": (3, H, W), "tokens": MultiDiscrete}``: conv encoder + token embedding.

    SB3 hands the extractor pixels scaled to [0, 1] and the tokens as a multi-hot vector (one
    one-hot per component, concatenated); the tokens go through a learned linear embedding, so a
    new combination of seen tokens is a new input the network can act on, not a new index.
    """

    def __init__(
        self,
        observation_space: spaces.Dict,
        channels: int = 32,
        layers: int = 4,
        features_dim: int = 50,
        token_dim: int = 16,
    ):
        if not isinstance(observation_space, spaces.Dict) or set(observation_space.spaces) != {"pixels", "tokens"}:
            raise ValueError(
                f"PixelTokenExtractor needs a Dict space with 'pixels' and 'tokens', got {observation_space}"
            )
        super().__init__(observation_space, features_dim + token_dim)
        in_channels = observation_space["pixels"].shape[0]
        convs: list[nn.Module] = [nn.Conv2d(in_channels, channels, 3, stride=2), nn.ReLU()]
        for _ in range(layers - 1):
            convs += [nn.Conv2d(channels, channels, 3, stride=1), nn.ReLU()]
        self.convs = nn.Sequential(*convs, nn.Flatten())
        with th.no_grad():
            flat = self.convs(th.zeros(1, *observation_space["pixels"].shape)).shape[1]
        self.trunk = nn.Sequential(nn.Linear(flat, features_dim), nn.LayerNorm(features_dim), nn.Tanh())
        self.token_embedding = _token_embedding(observation_space, token_dim)

    def forward(self, observations: dict[str, th.Tensor]) -> th.Tensor:
        pixels = self.trunk(self.convs(observations["pixels"] - 0.5))
        if self.token_embedding is None:
            return pixels
        return th.cat([pixels, self.token_embedding(observations["tokens"])], dim=1)


class StateTokenExtractor(BaseFeaturesExtractor):
    """Features of ``{"state": (39,), "tokens": MultiDiscrete}``: an MLP on Meta-World's state vector
    concatenated with the token embedding.

    ``state_layers`` are the MLP's widths (ReLU after each); with none the state passes as it is,
    so that the actor's and critic's own MLPs see it directly, as SB3's SAC does on vector
    observations. The tokens, as for pixels, go through a learned linear embedding: the task is
    known to the policy only by its verb and object, never by an index.
    """

    def __init__(
        self, observation_space: spaces.Dict, state_layers: list[int] | tuple[int, ...] = (), token_dim: int = 16
    ):
        if not isinstance(observation_space, spaces.Dict) or set(observation_space.spaces) != {"state", "tokens"}:
            raise ValueError(
                f"StateTokenExtractor needs a Dict space with 'state' and 'tokens', got {observation_space}"
            )
        (state_dim,) = observation_space["state"].shape
        layers: list[nn.Module] = []
        width = state_dim
        for hidden in state_layers:
            layers += [nn.Linear(width, hidden), nn.ReLU()]
            width = hidden
        super().__init__(observation_space, width + token_dim)
        self.state_mlp = nn.Sequential(*layers)  # identity without layers
        self.token_embedding = _token_embedding(observation_space, token_dim)

    def forward(self, observations: dict[str, th.Tensor]) -> th.Tensor:
        state = self.state_mlp(observations["state"].float())
        if self.token_embedding is None:
            return state
        return th.cat([state, self.token_embedding(observations["tokens"])], dim=1)


def _token_embedding(observation_space: spaces.Dict, token_dim: int) -> nn.Linear | None:
    """The learned linear embedding of the multi-hot tokens, or none for ``token_dim=0`` (no task input)."""
    if token_dim < 0:
        raise ValueError(f"token_dim must be >= 0 (0: no task input), got {token_dim}")
    if token_dim == 0:
        return None
    return nn.Linear(int(np.sum(observation_space["tokens"].nvec)), token_dim)


def random_shift(pixels: th.Tensor, pad: int) -> th.Tensor:
    """DrQ's augmentation: pad by ``pad`` (replicating the border) and crop back at a random offset,
    independently per image. Works on (N, C, H, W) uint8 or float tensors; returns float."""
    if pad <= 0:
        return pixels.float()
    n, _, h, w = pixels.shape
    padded = F.pad(pixels.float(), (pad, pad, pad, pad), mode="replicate")
    # integer shifts via a sampling grid (exact pixel offsets with align_corners=False)
    eps_h, eps_w = 1.0 / (h + 2 * pad), 1.0 / (w + 2 * pad)
    ys = th.linspace(-1.0 + eps_h, 1.0 - eps_h, h + 2 * pad, device=pixels.device)[:h]
    xs = th.linspace(-1.0 + eps_w, 1.0 - eps_w, w + 2 * pad, device=pixels.device)[:w]
    grid_y, grid_x = th.meshgrid(ys, xs, indexing="ij")
    base = th.stack([grid_x, grid_y], dim=-1).unsqueeze(0).expand(n, h, w, 2)
    shift = th.randint(0, 2 * pad + 1, size=(n, 1, 1, 2), device=pixels.device).float()
    shift = shift * th.tensor([2.0 / (w + 2 * pad), 2.0 / (h + 2 * pad)], device=pixels.device)
    return F.grid_sample(padded, base + shift, padding_mode="zeros", align_corners=False)


class DetachedEncoderActor(Actor):
    """SB3's SAC actor, reading the shared encoder's features without passing gradients back to it."""

    def extract_features(self, obs, features_extractor):  # type: ignore[override]
        return super().extract_features(obs, features_extractor).detach()


class MTSACPolicy(MultiInputPolicy):
    """SB3's SAC policy with one encoder shared by actor and critic and trained by the critic loss.

    The actor's optimizer holds the actor's own layers only; the critic's holds the critic and the
    encoder. The target critic has its own encoder copy, updated by Polyak averaging.
    """

    def __init__(self, *args, **kwargs):
        kwargs["share_features_extractor"] = True
        super().__init__(*args, **kwargs)

    def make_actor(self, features_extractor=None) -> Actor:
        actor_kwargs = self._update_features_extractor(self.actor_kwargs, features_extractor)
        return DetachedEncoderActor(**actor_kwargs).to(self.device)

    def _build(self, lr_schedule) -> None:
        self.actor = self.make_actor()
        self.critic = self.make_critic(features_extractor=self.actor.features_extractor)
        # SB3's critic computes shared features under no_grad; here the critic is what trains them
        self.critic.share_features_extractor = False
        actor_parameters = [p for n, p in self.actor.named_parameters() if not n.startswith("features_extractor.")]
        self.actor.optimizer = self.optimizer_class(actor_parameters, lr=lr_schedule(1), **self.optimizer_kwargs)
        self.critic.optimizer = self.optimizer_class(
            self.critic.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs
        )
        self.critic_target = self.make_critic(features_extractor=None)
        self.critic_target.share_features_extractor = False
        self.critic_target.load_state_dict(self.critic.state_dict())
        self.critic_target.set_training_mode(False)
