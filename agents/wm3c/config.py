"""WM3C's config: one flat dataclass loaded from ``presets.yaml`` with ``--set key=value`` overrides.

Model sizes are *per component*: with ``factorized: true`` and ``m`` language components the latent
has ``m`` components of ``deter`` deterministic units and ``stoch x classes`` categorical variables
each; with ``factorized: false`` (the DreamerV3-like baseline) it is one latent of the same total
size (``m * deter`` units, ``m * stoch`` variables), without token or task conditioning.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from agents.common import ConfigError, load_config, require_at_least

PRESETS_FILE = Path(__file__).with_name("presets.yaml")

__all__ = ["PRESETS_FILE", "WM3CConfig", "load_wm3c_config"]


@dataclass
class WM3CConfig:
    # ---- ablation switches
    factorized: bool = True
    mutual_information: bool = True
    masks: bool = True
    task_embedding: bool = True
    # ---- sizes (per component)
    deter: int = 512
    stoch: int = 16
    classes: int = 32
    hidden: int = 512
    units: int = 512
    layers: int = 2
    encoder: Literal["mlp", "cnn"] = "cnn"
    cnn_depth: int = 48
    image_size: int = 64
    task_dim: int = 128
    token_dim: int = 128
    unimix: float = 0.01
    # what each component's transition model reads of s_{t-1}: "all" components' stochastic parts
    # (the paper's p(c_i,t | e_i, s_{t-1}, a_{t-1})) or only its "own" (no cross-component dynamics)
    transition_inputs: Literal["all", "own"] = "all"
    # whether the representation model reads the token embedding e_i (the paper's q(c_i | h_t, e_i, ...))
    posterior_tokens: bool = True
    reward_bins: int = 255
    # identify: a fixed linear normalization of the observations, fitted on the train rollouts and
    # applied to every split before the encoder (and symlog, if on): "none", "standardize" (each dim
    # by its mean and std) or
    # "whiten" (ZCA: zero mean, identity covariance; CompSynth's observation covariance has principal
    # standard deviations from 0.04 to 1.7, so reconstruction would neglect whole latent directions)
    obs_normalize: Literal["none", "standardize", "whiten"] = "none"
    # vector observations: whether the MLP encoder reads symlog(obs) and the decoder predicts it
    # (DreamerV3's default, for inputs of unknown scale). Off, both work on the observation itself
    # with the plain squared error: for observations already normalized to unit scale, symlog only
    # compresses the tails (its slope is 1/3 at 2 standard deviations), where reconstruction errors
    # then count 9x less. Images are never symlogged.
    symlog_obs: bool = True
    # identify: the features of each estimated block scored by block R^2 (WorldModel.component_features):
    # "state" (the component's deterministic state and the one-hot most likely class of each of its
    # stochastic variables), "mode" (those one-hots alone) or "probs" (the posterior class
    # probabilities); the other kinds are scored too and reported beside it
    block_features: Literal["state", "mode", "probs"] = "state"
    # ---- world-model objective: alpha*l_rep + lambda*l_trans + beta*l_mi + gamma*l_spar
    rep_scale: float = 1.0  # alpha
    trans_scale: float = 1.0  # lambda
    mi_scale: float = 0.1  # beta (end value of its cosine schedule)
    sparsity_scale: float = 1.0  # gamma
    kl_dyn: float = 0.5
    kl_rep: float = 0.1
    free_bits: float = 1.0
    # not in the paper (0 there): weight of the posterior's entropy (nats, summed over a step's
    # stochastic variables), added to the loss to sharpen the codes; no preset uses it (it did not
    # raise CompSynth's block R^2: docs/results.md, run PE1)
    post_entropy: float = 0.0
    # ---- sparsity masks
    sparsity_rate: float = 0.25
    sparsity_warmup: int = 10000
    # ---- MINE
    mine_hidden: int = 128
    mine_past: bool = True  # condition the estimators on s_{t-1}, a_{t-1} (the paper's tau = 1); false: tau = 0
    # what the estimators read of c_k,t: the posterior class "probs", the one-hot "sample" the
    # decoders receive (straight-through gradients), which leaves no room to hide information in
    # small probability changes that the decoders never see, or "state": the component's
    # deterministic state followed by that sample
    mine_features: Literal["probs", "sample", "state"] = "probs"
    mine_updates: int = 1  # estimator steps per world-model update (they must keep up with the latents)
    mine_samples: int = 512  # (batch, time) samples per update fed to the estimators
    mine_lr: float = 1e-4
    mine_ma_rate: float = 0.01
    mine_optimize_after: int = 0
    mine_maximize_after: int = 10000
    mine_minimize_after: int = 10000
    mi_anneal_steps: int = 10000
    # ---- optimization
    lr: float = 1e-4
    eps: float = 1e-8
    grad_clip: float = 1000.0
    batch_size: int = 50
    batch_length: int = 50
    # ---- runs (identify / pretrain)
    steps: int = 10000
    episodes: int = 240
    eval_episodes: int = 96
    episode_length: int = 50
    imagine_horizon: int = 15
    fit_size: int = 2000
    eval_size: int = 1000
    log_every: int = 50
    eval_every: int = 0
    checkpoint_every: int = 500
    device: str = "cpu"
    seed: int = 0

    def __post_init__(self) -> None:
        positive = (
            "deter stoch classes hidden units layers cnn_depth image_size task_dim token_dim reward_bins "
            "mine_hidden mine_updates mine_samples batch_size batch_length steps episodes eval_episodes episode_length "
            "imagine_horizon fit_size eval_size log_every checkpoint_every"
        ).split()
        require_at_least(self, 1, positive)
        non_negative = (
            "rep_scale trans_scale mi_scale sparsity_scale kl_dyn kl_rep free_bits post_entropy sparsity_warmup "
            "mine_optimize_after mine_maximize_after mine_minimize_after mi_anneal_steps eval_every"
        ).split()
        require_at_least(self, 0, non_negative)
        if not 0 <= self.unimix < 1:
            raise ConfigError(f"unimix must be in [0, 1), got {self.unimix!r}")
        if not 0 <= self.sparsity_rate < 1:
            raise ConfigError(f"sparsity_rate must be in [0, 1), got {self.sparsity_rate!r}")
        if not 0 < self.mine_ma_rate <= 1:
            raise ConfigError(f"mine_ma_rate must be in (0, 1], got {self.mine_ma_rate!r}")
        for name in ("lr", "mine_lr", "eps", "grad_clip"):
            if getattr(self, name) <= 0:
                raise ConfigError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if self.reward_bins < 2:
            raise ConfigError(f"reward_bins must be >= 2, got {self.reward_bins!r}")
        if self.encoder == "cnn" and (self.image_size < 16 or self.image_size & (self.image_size - 1)):
            raise ConfigError(f"image_size must be a power of two >= 16 for the CNN, got {self.image_size!r}")

    # effective switches: the unfactorized baseline has no components to condition or constrain
    @property
    def use_tokens(self) -> bool:
        return self.factorized

    @property
    def use_task_embedding(self) -> bool:
        return self.factorized and self.task_embedding

    @property
    def use_mi(self) -> bool:
        return self.factorized and self.mutual_information


def load_wm3c_config(preset: str = "tiny", overrides=None) -> WM3CConfig:
    """Preset ``preset`` of ``presets.yaml`` with ``overrides`` (``["k=v", ...]`` or a mapping)."""
    return load_config(WM3CConfig, PRESETS_FILE, preset, overrides)
