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
    # the baseline's conditioning (factorized: false only): false is the DreamerV3-like baseline
    # without tokens or task embedding; true keeps both (its one latent reads every token embedding),
    # so that a comparison with WM3C isolates factorization from conditioning
    baseline_tokens: bool = False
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
    # ---- behaviour (actor-critic in imagination, DreamerV3)
    actor_layers: int = 3
    actor_units: int = 640
    horizon: int = 15
    imag_starts: int = 0  # replayed states imagination starts from per update (0: all batch x length)
    discount: float = 0.997
    return_lambda: float = 0.95
    actor_entropy: float = 3e-4
    actor_lr: float = 3e-5
    critic_lr: float = 3e-5
    critic_ema: float = 0.98  # decay of the slow target critic
    critic_slow_reg: float = 1.0  # weight of the regularizer towards the slow critic
    return_norm_decay: float = 0.99  # EMA decay of the 5th and 95th return percentiles
    actor_min_std: float = 0.1
    actor_max_std: float = 1.0
    # ---- online training (wm3c train): steps, prefill and the eval/checkpoint periods count env steps
    train_ratio: float = 500.0  # replayed steps per env step: updates = env steps * ratio / (batch x length)
    prefill: int = 5000  # env steps of uniform random actions before the first update
    replay_capacity: int = 1000000  # env steps kept (oldest episodes dropped first)
    eval_episodes_per_task: int = 10  # episodes per task of each periodic evaluation (wm3c train)
    adapt_sparsity_rate: float = 0.35  # the adaptation table's sparsity threshold
    task_map_scale: float = 1.0  # weight of the token-to-task-embedding map's regression loss
    # ---- runs (identify / pretrain / train)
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
            "imagine_horizon fit_size eval_size log_every checkpoint_every actor_layers actor_units horizon "
            "replay_capacity eval_episodes_per_task"
        ).split()
        require_at_least(self, 1, positive)
        non_negative = (
            "rep_scale trans_scale mi_scale sparsity_scale kl_dyn kl_rep free_bits post_entropy sparsity_warmup "
            "mine_optimize_after mine_maximize_after mine_minimize_after mi_anneal_steps eval_every actor_entropy "
            "critic_slow_reg prefill task_map_scale imag_starts"
        ).split()
        require_at_least(self, 0, non_negative)
        if not 0 <= self.unimix < 1:
            raise ConfigError(f"unimix must be in [0, 1), got {self.unimix!r}")
        if not 0 <= self.sparsity_rate < 1:
            raise ConfigError(f"sparsity_rate must be in [0, 1), got {self.sparsity_rate!r}")
        if not 0 < self.mine_ma_rate <= 1:
            raise ConfigError(f"mine_ma_rate must be in (0, 1], got {self.mine_ma_rate!r}")
        for name in ("discount", "return_lambda", "critic_ema", "return_norm_decay"):
            if not 0 <= getattr(self, name) <= 1:
                raise ConfigError(f"{name} must be in [0, 1], got {getattr(self, name)!r}")
        if not 0 < self.actor_min_std <= self.actor_max_std:
            raise ConfigError(
                f"actor_min_std must be > 0 and <= actor_max_std, got {self.actor_min_std!r}, {self.actor_max_std!r}"
            )
        if not 0 <= self.adapt_sparsity_rate < 1:
            raise ConfigError(f"adapt_sparsity_rate must be in [0, 1), got {self.adapt_sparsity_rate!r}")
        for name in ("lr", "mine_lr", "eps", "grad_clip", "actor_lr", "critic_lr", "train_ratio"):
            if getattr(self, name) <= 0:
                raise ConfigError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if self.reward_bins < 2:
            raise ConfigError(f"reward_bins must be >= 2, got {self.reward_bins!r}")
        if self.encoder == "cnn" and (self.image_size < 16 or self.image_size & (self.image_size - 1)):
            raise ConfigError(f"image_size must be a power of two >= 16 for the CNN, got {self.image_size!r}")

    # effective switches: the unfactorized baseline has no components to condition or constrain
    @property
    def use_tokens(self) -> bool:
        return self.factorized or self.baseline_tokens

    @property
    def use_task_embedding(self) -> bool:
        return self.task_embedding and (self.factorized or self.baseline_tokens)

    @property
    def variant(self) -> str:
        """The agent's name in reports: ``wm3c``, ``dreamerv3`` or ``dreamerv3+tokens`` (the baselines)."""
        if self.factorized:
            return "wm3c"
        return "dreamerv3+tokens" if self.baseline_tokens else "dreamerv3"

    @property
    def use_mi(self) -> bool:
        return self.factorized and self.mutual_information


def load_wm3c_config(preset: str = "tiny", overrides=None) -> WM3CConfig:
    """Preset ``preset`` of ``presets.yaml`` with ``overrides`` (``["k=v", ...]`` or a mapping)."""
    return load_config(WM3CConfig, PRESETS_FILE, preset, overrides)
