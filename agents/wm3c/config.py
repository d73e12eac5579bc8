"""WM3C's config: a dataclass of sections loaded from ``presets.yaml``, with ``--set`` overrides.

Sections (each its own dataclass; ``cfg.model.deter``, ``cfg.behavior.horizon``, ...):

- ``model``: the world model's architecture and switches (sizes per component, encoder, conditioning);
- ``loss``: the world-model objective's weights and KL settings;
- ``sparsity``: the gated decoding masks (switch, threshold schedule, adaptation threshold);
- ``mine``: the MI constraints (switch, estimators, their schedule);
- ``optim``: the optimizers (world-model learning rate; eps and gradient clip of every optimizer) and
  the batch every update draws;
- ``behavior``: the actor-critic learned in imagination (DreamerV3);
- ``run``: a run's budget and schedule (steps, replay, evaluation, checkpoints, seed, device);
- ``offline``: the episodes of offline runs (``wm3c identify``, ``wm3c pretrain``) and identify's
  normalization and scoring.

Every key name is unique across the sections, so a key may be given by itself (``--set deter=64``,
YAML ``deter: 64``) as well as dotted (``--set model.deter=64``): :func:`nest_keys`. Saved configs of
older layouts are brought up to date by ``wm3c migrate`` (:mod:`agents.wm3c.migrate`).

Model sizes are *per component*: with ``factorized: true`` and ``m`` language components the latent
has ``m`` components of ``deter`` deterministic units and ``stoch x classes`` categorical variables
each; with ``factorized: false`` (the DreamerV3-like baseline) it is one latent of the same total
size (``m * deter`` units, ``m * stoch`` variables), without token or task conditioning.

Over 400 lines, for a reason: this is WM3C's schema, every key with its default, its check and its
meaning next to each other, and key names must be unique across sections (:func:`nest_keys` finds
a key by itself from that); the sections split over modules would hide a clash of names.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from agents.common import ConfigError, config_diff, config_from_dict, load_presets, parse_overrides, require_at_least

PRESETS_FILE = Path(__file__).with_name("presets.yaml")

__all__ = [
    "ADDED_KEYS",
    "FLAT_KEYS",
    "PRESETS_FILE",
    "SECTIONS",
    "WM3CConfig",
    "config_mismatch",
    "load_wm3c_config",
    "nest_keys",
    "resolve_encoder",
    "wm3c_config_from_dict",
]


def _require_in(cfg: Any, section: str, name: str, low: float, high: float, closed: str = "[]") -> None:
    """A :class:`ConfigError` unless ``low <= value <= high`` (``closed`` says which ends are included)."""
    value = getattr(cfg, name)
    above = value >= low if closed[0] == "[" else value > low
    below = value <= high if closed[1] == "]" else value < high
    if not (above and below):
        raise ConfigError(f"{section}.{name} must be in {closed[0]}{low}, {high}{closed[1]}, got {value!r}")


def _require_positive(cfg: Any, section: str, names: tuple[str, ...]) -> None:
    for name in names:
        if getattr(cfg, name) <= 0:
            raise ConfigError(f"{section}.{name} must be > 0, got {getattr(cfg, name)!r}")


@dataclass
class ModelConfig:
    """The world model: switches, sizes (per component), encoder and decoders."""

    factorized: bool = True  # false: the unfactorized (DreamerV3-like) baseline
    task_embedding: bool = True
    # the baseline's conditioning (factorized: false only): false is the DreamerV3-like baseline
    # without tokens or task embedding; true keeps both (its one latent reads every token embedding),
    # so that a comparison with WM3C isolates factorization from conditioning
    baseline_tokens: bool = False
    deter: int = 512
    stoch: int = 16
    classes: int = 32
    hidden: int = 512
    units: int = 512
    layers: int = 2
    # the visual module: "auto" follows the observation space (resolve_encoder: "cnn" for images, at
    # the space's size, "mlp" for vectors), or "cnn", "mlp", "mae" (the masked autoencoder, images only)
    encoder: Literal["auto", "mlp", "cnn", "mae"] = "auto"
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
    # vector observations: whether the MLP encoder reads symlog(obs) and the decoder predicts it
    # (DreamerV3's default, for inputs of unknown scale). Off, both work on the observation itself
    # with the plain squared error: for observations already normalized to unit scale, symlog only
    # compresses the tails (its slope is 1/3 at 2 standard deviations), where reconstruction errors
    # then count 9x less. Images are never symlogged.
    symlog_obs: bool = True
    # the RSSM state a sequence starts from: "zeros", or "learned" (DreamerV3's: h_0 = tanh(w) of a
    # trained vector w, c_0 the mode of the prior at h_0) # dreamerv3 8fa35f8 nets.py:45-49, configs.yaml:67
    initial_state: Literal["zeros", "learned"] = "zeros"
    # encoder mae (agents/wm3c/mae.py): the masked autoencoder of Masked World Models (Seo et al., 2023),
    # sizes from the paper's table "MAE and ViT hyperparameters" (MWM 8394788 configs.yaml:44-46)
    mae_patch: int = 8  # patch size: the image is a (image_size / mae_patch)^2 grid of patch tokens
    mae_dim: int = 256  # the MAE encoder's embedding (the features' channels, the table's "input channels")
    mae_depth: int = 4
    mae_heads: int = 4
    mae_mask_ratio: float = 0.75  # the fraction of patches hidden from the encoder when the MAE trains
    mae_decoder_dim: int = 256
    mae_decoder_depth: int = 3
    mae_decoder_heads: int = 4
    # convolutions (log2(mae_patch) of stride 2, then a 1x1) embed the patches instead of one linear map
    # per patch # MWM 8394788 mwm/common/mae.py:122-135
    mae_early_conv: bool = True
    # a reward token in the MAE decoder, trained to predict the frame's reward (symlog squared error)
    # # MWM 8394788 mwm/common/mae.py:274-283,308-315,347-352
    mae_reward: bool = True
    # which patches the reconstruction loss averages over: "masked" (the hidden ones, He et al.'s MAE)
    # or "all" (MWM's default: masked_decoder_loss=False, mwm/common/mae.py:341-344)
    mae_loss_patches: Literal["masked", "all"] = "masked"
    # pixels in: "imagenet" ((x/255 - mean) / std of ImageNet, MWM agent.py:290-311) or "centered" (x/255 - 0.5)
    mae_pixel_norm: Literal["imagenet", "centered"] = "imagenet"
    # frames of each update's batch the MAE reconstructs (the first N of the flattened B x T; 0: all).
    # MWM draws its own batches of 32 x 32 frames (configs.yaml:30)
    mae_frames: int = 0
    # the world model's small ViTs on the MAE's features (MWM configs.yaml:46, wm_flat_vit): an encoder
    # (mean-pooled into the embedding x_t) and a decoder that predicts the features from the latent
    vit_dim: int = 128
    vit_depth: int = 2
    vit_heads: int = 4
    vit_decoder_depth: int = 2
    # dynamics-only adaptation: whether the two small ViTs are trained too (false: frozen with the MAE,
    # the visual module; the paper names only the dynamics module, task encoder, masks and policy)
    adapt_vit: bool = False

    def __post_init__(self) -> None:
        positive = ("deter", "stoch", "classes", "hidden", "units", "layers", "cnn_depth", "image_size")
        require_at_least(self, 1, (*positive, "task_dim", "token_dim", "reward_bins"), prefix="model.")
        _require_in(self, "model", "unimix", 0, 1, "[)")
        if self.reward_bins < 2:
            raise ConfigError(f"model.reward_bins must be >= 2, got {self.reward_bins!r}")
        if self.encoder == "cnn" and (self.image_size < 16 or self.image_size & (self.image_size - 1)):
            raise ConfigError(f"model.image_size must be a power of two >= 16 for the CNN, got {self.image_size!r}")
        mae = ("mae_patch", "mae_dim", "mae_depth", "mae_heads", "mae_decoder_dim", "mae_decoder_depth")
        require_at_least(self, 1, (*mae, "mae_decoder_heads", "vit_dim", "vit_depth", "vit_heads"), prefix="model.")
        require_at_least(self, 0, ("mae_frames", "vit_decoder_depth"), prefix="model.")
        _require_in(self, "model", "mae_mask_ratio", 0, 1, "[)")
        if self.encoder == "mae":
            self._check_mae()

    def _check_mae(self) -> None:
        """The MAE's shapes fit: patches tile the image, heads divide their embeddings."""
        if self.image_size % self.mae_patch:
            raise ConfigError(f"model.mae_patch must divide image_size {self.image_size}, got {self.mae_patch!r}")
        if self.mae_early_conv and (self.mae_patch < 2 or self.mae_patch & (self.mae_patch - 1)):
            raise ConfigError(
                f"model.mae_patch must be a power of two >= 2 with mae_early_conv (stride-2 convolutions), "
                f"got {self.mae_patch!r}"
            )
        for dim, heads in (
            ("mae_dim", "mae_heads"),
            ("mae_decoder_dim", "mae_decoder_heads"),
            ("vit_dim", "vit_heads"),
        ):
            if getattr(self, dim) % getattr(self, heads) or getattr(self, dim) % 4:
                raise ConfigError(
                    f"model.{dim} must be a multiple of 4 (the 2-D sin-cos position embedding) and of model.{heads} "
                    f"({getattr(self, heads)}), got {getattr(self, dim)!r}"
                )
        if self.mae_early_conv and self.mae_dim % (self.mae_patch // 2):
            raise ConfigError(
                f"model.mae_dim must be a multiple of mae_patch / 2 ({self.mae_patch // 2}) for the early "
                f"convolutions' channels, got {self.mae_dim!r}"
            )
        kept = int((self.image_size // self.mae_patch) ** 2 * (1 - self.mae_mask_ratio))  # as random_masking
        if kept < 1:
            raise ConfigError(
                f"model.mae_mask_ratio {self.mae_mask_ratio} hides every one of the "
                f"{(self.image_size // self.mae_patch) ** 2} patches; lower it or mae_patch"
            )


@dataclass
class LossConfig:
    """The world-model objective: alpha*l_rep + lambda*l_trans + beta*l_mi + gamma*l_spar (+ the extras)."""

    rep_scale: float = 1.0  # alpha
    trans_scale: float = 1.0  # lambda
    mi_scale: float = 0.1  # beta (end value of its cosine schedule, mine.mi_anneal_steps)
    sparsity_scale: float = 1.0  # gamma
    kl_dyn: float = 0.5
    kl_rep: float = 0.1
    free_bits: float = 1.0
    # not in the paper (0 there): weight of the posterior's entropy (nats, summed over a step's
    # stochastic variables), added to the loss to sharpen the codes; no preset uses it
    # (what it did on CompSynth: docs/results.md, "Findings behind the WM3C config and presets")
    post_entropy: float = 0.0
    task_map_scale: float = 1.0  # weight of the token-to-task-embedding map's regression loss

    def __post_init__(self) -> None:
        names = ("rep_scale", "trans_scale", "mi_scale", "sparsity_scale", "kl_dyn", "kl_rep", "free_bits")
        require_at_least(self, 0, (*names, "post_entropy", "task_map_scale"), prefix="loss.")


@dataclass
class SparsityConfig:
    """The gated sparsity masks on what the decoders read (threshold on a cosine warmup)."""

    masks: bool = True
    sparsity_rate: float = 0.25
    sparsity_warmup: int = 10000
    adapt_sparsity_rate: float = 0.35  # the adaptation table's sparsity threshold
    # the gates' start b_gate and their own Adam learning rate (None: optim.lr). The defaults are the
    # behaviour without the keys (ADDED_KEYS); every preset sets 0.0 and 1e-3 (see masks.py).
    gate_init: float = 1.0
    gate_lr: float | None = None

    def __post_init__(self) -> None:
        require_at_least(self, 0, ("sparsity_warmup",), prefix="sparsity.")
        _require_in(self, "sparsity", "sparsity_rate", 0, 1, "[)")
        _require_in(self, "sparsity", "adapt_sparsity_rate", 0, 1, "[)")
        if not math.isfinite(self.gate_init):
            raise ConfigError(f"sparsity.gate_init must be a finite number, got {self.gate_init!r}")
        if self.gate_lr is not None and not (math.isfinite(self.gate_lr) and self.gate_lr > 0):
            raise ConfigError(f"sparsity.gate_lr must be > 0 (or null: optim.lr), got {self.gate_lr!r}")


@dataclass
class MineConfig:
    """The mutual-information constraints: MINE estimators and when they are optimized, maximized, minimized."""

    mutual_information: bool = True
    mine_hidden: int = 128
    mine_past: bool = True  # condition the estimators on s_{t-1}, a_{t-1} (the paper's tau = 1); false: tau = 0
    # what the estimators read of c_k,t: the posterior class "probs", the one-hot "sample" the
    # decoders receive (straight-through gradients), which leaves no room to hide information in
    # small probability changes that the decoders never see, or "state": the component's
    # deterministic state followed by that sample
    mine_features: Literal["probs", "sample", "state"] = "probs"
    # what the max estimators I(l_i; c_i,t, s_{t-1}, a_{t-1}) read under mine_features "state":
    # "features", the same as the min estimators; "stoch", the stochastic one-hots only (of c_i and
    # of s_{t-1}), the part the token must be recovered from: h_i receives l_i's embedding directly,
    # so from the state the bound reaches H(l_i) = log |V| within a few estimator steps and says nothing
    mine_max_input: Literal["features", "stoch"] = "features"
    mine_updates: int = 1  # estimator steps per world-model update (they must keep up with the latents)
    mine_samples: int = 512  # (batch, time) samples per update fed to the estimators
    mine_lr: float = 1e-4
    mine_ma_rate: float = 0.01
    mine_optimize_after: int = 0
    mine_maximize_after: int = 10000
    mine_minimize_after: int = 10000
    mi_anneal_steps: int = 10000

    def __post_init__(self) -> None:
        require_at_least(self, 1, ("mine_hidden", "mine_updates", "mine_samples"), prefix="mine.")
        after = ("mine_optimize_after", "mine_maximize_after", "mine_minimize_after", "mi_anneal_steps")
        require_at_least(self, 0, after, prefix="mine.")
        _require_in(self, "mine", "mine_ma_rate", 0, 1, "(]")
        _require_positive(self, "mine", ("mine_lr",))
        if self.mine_max_input == "stoch" and self.mine_features != "state":
            raise ConfigError(
                f"mine.mine_max_input='stoch' drops the deterministic part of mine_features='state'; with "
                f"mine_features={self.mine_features!r} every estimator reads only the stochastic part already "
                "(set mine_max_input: features, or mine_features: state)"
            )


@dataclass
class OptimConfig:
    """The optimizers (the world model's learning rate; eps and clip of every one) and each update's batch."""

    lr: float = 1e-4
    eps: float = 1e-8
    grad_clip: float = 1000.0
    batch_size: int = 50
    batch_length: int = 50
    # the MAE's own optimizer (AdamW, decoupled from the world model's as in MWM: agent.py:138-146):
    # its learning rate, linear warmup (updates) and weight decay # MWM 8394788 configs.yaml:60
    mae_lr: float = 3e-4
    mae_warmup: int = 2500
    mae_weight_decay: float = 1e-6
    mae_grad_clip: float = 100.0  # the MAE's gradient-norm clip (MWM configs.yaml:60)
    # MAE-only updates before the world model's first (its own batches; 0: none): MWM trains the MAE
    # alone for its first 5000 # MWM 8394788 configs.yaml:20, train.py:189-192
    mae_pretrain_updates: int = 0
    # frames of the MAE's own batch, drawn apart from the world model's windows (0: the MAE trains on the
    # world model's batch, cut by model.mae_frames) # MWM 8394788 configs.yaml:28, train.py:175
    mae_batch: int = 0
    # steps of each window the MAE's own batch is drawn as (mae_batch / mae_batch_length windows; 1:
    # single frames); MWM draws 32 windows of 32 steps (mae_dataset: {batch: 32, length: 32}, configs.yaml:28)
    mae_batch_length: int = 1

    def __post_init__(self) -> None:
        require_at_least(self, 1, ("batch_size", "batch_length", "mae_batch_length"), prefix="optim.")
        if self.mae_batch % self.mae_batch_length:
            raise ConfigError(
                f"optim.mae_batch ({self.mae_batch}) must be a multiple of optim.mae_batch_length "
                f"({self.mae_batch_length}): the MAE's batch is mae_batch / mae_batch_length windows"
            )
        require_at_least(
            self, 0, ("mae_warmup", "mae_weight_decay", "mae_pretrain_updates", "mae_batch"), prefix="optim."
        )
        _require_positive(self, "optim", ("lr", "eps", "grad_clip", "mae_lr", "mae_grad_clip"))


@dataclass
class BehaviorConfig:
    """The actor-critic learned in imagination (DreamerV3)."""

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
    # how the actor's gradient is estimated: "reinforce" (score function, DreamerV3's published
    # recipe), "dynamics" (backpropagation through the imagined trajectory; continuous actions only)
    # or "auto": dynamics for Box actions and reinforce for Discrete ones, as the 2023 release
    # (actor_grad_cont: backprop, actor_grad_disc: reinforce) # dreamerv3 8fa35f8 configs.yaml:84-85
    actor_grad: Literal["reinforce", "dynamics", "auto"] = "reinforce"
    # how an imagined Box action is bounded before the transition reads it: "clamp" to [-1, 1] (its
    # gradient is zero outside), or "rescale" by a * sg(1 / max(1, |a|)) (the same value, a gradient
    # everywhere) # dreamerv3 8fa35f8 nets.py:106-108 (action_clip: 1.0)
    action_bound: Literal["clamp", "rescale"] = "clamp"
    # whether the actor reads stop-gradient states in imagination, actor(sg(s)): with actor_grad
    # dynamics the actor's gradient then flows through its actions only # dreamerv3 8fa35f8 agent.py:267
    actor_detach_input: bool = False
    # weight of a second critic loss on the replayed sequences: lambda-returns of the replayed rewards
    # and continuations, bootstrapped at every step from the imagined return started there (0: off)
    # # dreamerv3 e3f0224 agent.py:219-234, 449-475 (repl_loss), configs.yaml:86 (repval: 0.3)
    critic_replay: float = 0.0
    # one return normalizer for all tasks ("shared"), or one per task ("per_task"): each task's
    # advantages are divided by its own return range # dreamerv3 8fa35f8 agent.py:254-255 (one per critic)
    return_norm: Literal["shared", "per_task"] = "shared"
    # how the actor's (return-normalized) advantages are normalized once more: "none", or "meanstd",
    # minus the EMA of their mean and divided by the EMA of their std (rate 0.01, debiased), which
    # removes the offset a lagging critic leaves in every advantage
    # # dreamerv3 e3f0224 agent.py:407-410 (advnorm), configs.yaml:113, embodied/jax/utils.py:16-91 (Normalize)
    advantage_norm: Literal["none", "meanstd"] = "none"
    # Adam eps and gradient-norm clip of the actor's and critic's optimizers (null: optim.eps, optim.grad_clip)
    # # dreamerv3 8fa35f8 configs.yaml:80-81 (eps 1e-5, clip 100)
    behavior_eps: float | None = None
    behavior_grad_clip: float | None = None

    def __post_init__(self) -> None:
        require_at_least(self, 1, ("actor_layers", "actor_units", "horizon"), prefix="behavior.")
        names = ("imag_starts", "actor_entropy", "critic_slow_reg", "critic_replay")
        require_at_least(self, 0, names, prefix="behavior.")
        for name in ("behavior_eps", "behavior_grad_clip"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value > 0):
                raise ConfigError(f"behavior.{name} must be > 0 (or null: the optim section's), got {value!r}")
        for name in ("discount", "return_lambda", "critic_ema", "return_norm_decay"):
            _require_in(self, "behavior", name, 0, 1)
        if not 0 < self.actor_min_std <= self.actor_max_std:
            raise ConfigError(
                "behavior.actor_min_std must be > 0 and <= behavior.actor_max_std, "
                f"got {self.actor_min_std!r}, {self.actor_max_std!r}"
            )
        _require_positive(self, "behavior", ("actor_lr", "critic_lr"))


@dataclass
class RunConfig:
    """A run's budget and schedule. ``wm3c train`` counts env steps; identify and pretrain count updates."""

    steps: int = 10000
    train_ratio: float = 500.0  # replayed steps per env step: updates = env steps * ratio / (batch x length)
    prefill: int = 5000  # env steps of uniform random actions before the first update
    replay_capacity: int = 1000000  # env steps kept (oldest episodes dropped first)
    eval_every: int = 0
    eval_episodes_per_task: int = 10  # episodes per task of each periodic evaluation (wm3c train)
    log_every: int = 50
    checkpoint_every: int = 500
    device: str = "cpu"
    seed: int = 0
    # the protocol's evaluation seed of the periodic evaluations: the same episodes for every
    # training seed and every agent (paired), the training seed recorded as the report's run id
    eval_seed: int = 0
    # how the agent acts when evaluated (periodic evaluations, compenv eval): "mode", the most likely
    # action (greedy), or "sample", drawn from the actor as in training # dreamerv3 8fa35f8 agent.py:61-63
    eval_policy: Literal["mode", "sample"] = "mode"

    def __post_init__(self) -> None:
        positive = ("steps", "replay_capacity", "eval_episodes_per_task", "log_every", "checkpoint_every")
        require_at_least(self, 1, positive, prefix="run.")
        require_at_least(self, 0, ("prefill", "eval_every"), prefix="run.")
        _require_positive(self, "run", ("train_ratio",))


@dataclass
class OfflineConfig:
    """Offline runs: the episodes collected (identify, pretrain) and how identify normalizes and scores."""

    episodes: int = 240
    eval_episodes: int = 96
    episode_length: int = 50
    imagine_horizon: int = 15
    fit_size: int = 2000
    eval_size: int = 1000
    # identify: the draw of CompSynth's process trained and scored on (the env's process_seed):
    # tuning and held-out draws are told apart by it
    process_seed: int = 0
    # identify: settings of CompSynth's process beside the draw (the env's process_config, e.g.
    # {cross_coupling: 0.4} for components whose dynamics read each other); {}: the suite's process
    process_config: dict = field(default_factory=dict)
    # identify: a fixed linear normalization of the observations, fitted on the train rollouts and
    # applied to every split before the encoder (and symlog, if on): "none", "standardize" (each dim
    # by its mean and std) or "whiten" (ZCA: zero mean, identity covariance), for observations whose
    # principal directions differ widely in scale, where reconstruction would neglect the small ones
    obs_normalize: Literal["none", "standardize", "whiten"] = "none"
    # identify: the features of each estimated block scored by block R^2 (WorldModel.component_features):
    # "state" (the component's deterministic state and the one-hot most likely class of each of its
    # stochastic variables), "mode" (those one-hots alone) or "probs" (the posterior class
    # probabilities); the other kinds are scored too and reported beside it
    block_features: Literal["state", "mode", "probs"] = "state"
    # identify: keep the world model's weights every N updates (snapshots/step-N.pt) and score each
    # after training with block R^2 (block_features): the identification-over-training curve
    # (identification_curve.json); 0: no snapshots
    snapshot_every: int = 0

    def __post_init__(self) -> None:
        positive = ("episodes", "eval_episodes", "episode_length", "imagine_horizon", "fit_size", "eval_size")
        require_at_least(self, 1, positive, prefix="offline.")
        require_at_least(self, 0, ("process_seed", "snapshot_every"), prefix="offline.")


#: the sections of :class:`WM3CConfig`, by name
SECTIONS: dict[str, type] = {
    "model": ModelConfig,
    "loss": LossConfig,
    "sparsity": SparsityConfig,
    "mine": MineConfig,
    "optim": OptimConfig,
    "behavior": BehaviorConfig,
    "run": RunConfig,
    "offline": OfflineConfig,
}


@dataclass
class WM3CConfig:
    """Everything a WM3C run depends on (written to the run folder, checked on resume), by section."""

    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    sparsity: SparsityConfig = field(default_factory=SparsityConfig)
    mine: MineConfig = field(default_factory=MineConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    behavior: BehaviorConfig = field(default_factory=BehaviorConfig)
    run: RunConfig = field(default_factory=RunConfig)
    offline: OfflineConfig = field(default_factory=OfflineConfig)

    def __post_init__(self) -> None:
        starts, batch = self.behavior.imag_starts, self.optim.batch_size * self.optim.batch_length
        if self.behavior.critic_replay > 0 and 0 < starts < batch:
            raise ConfigError(
                f"behavior.critic_replay={self.behavior.critic_replay!r} bootstraps every replayed step from the "
                f"imagined return started there, so imagination must start from all {batch} states of the batch "
                f"(optim.batch_size x batch_length); got behavior.imag_starts={starts!r} (set it to 0: all)"
            )

    # effective switches: the unfactorized baseline has no components to condition or constrain
    @property
    def use_tokens(self) -> bool:
        return self.model.factorized or self.model.baseline_tokens

    @property
    def use_task_embedding(self) -> bool:
        return self.model.task_embedding and self.use_tokens

    @property
    def variant(self) -> str:
        """The agent's name in reports: ``wm3c``, ``dreamerv3`` or ``dreamerv3+tokens`` (the baselines)."""
        if self.model.factorized:
            return "wm3c"
        return "dreamerv3+tokens" if self.model.baseline_tokens else "dreamerv3"

    @property
    def use_mi(self) -> bool:
        return self.model.factorized and self.mine.mutual_information

    def flat(self) -> dict[str, Any]:
        """Every key by its own name (unique across sections) and its value, in :data:`FLAT_KEYS` order."""
        values = {name: getattr(getattr(self, _SECTION_OF[name]), name) for name in FLAT_KEYS}
        return {k: list(v) if isinstance(v, tuple) else v for k, v in values.items()}

    def replace(self, changes: Mapping[str, Any] | None = None, /, **keys: Any) -> WM3CConfig:
        """A copy with ``changes`` (keys by themselves or dotted, e.g. ``{"run.device": "cuda"}``) and
        ``keys`` (by themselves: ``cfg.replace(device="cuda")``) applied; values are checked again."""
        updates = nest_keys({**(changes or {}), **keys})
        return WM3CConfig(
            **{name: dataclasses.replace(getattr(self, name), **updates.get(name, {})) for name in SECTIONS}
        )


def _owners(sections: Mapping[str, type]) -> dict[str, list[str]]:
    """Each key name and the sections that have it (one each in :data:`SECTIONS`, as :data:`FLAT_KEYS` relies on)."""
    out: dict[str, list[str]] = {}
    for section, cls in sections.items():
        for f in dataclasses.fields(cls):
            out.setdefault(f.name, []).append(section)
    return out


_SECTION_OF = {name: owners[0] for name, owners in _owners(SECTIONS).items()}

#: every key, in the order :meth:`WM3CConfig.flat` and the agent's ``describe()`` (the report stamp)
#: list them: a fixed order, so that stamps of one config are one string whatever the sections' order.
#: A new key goes at the end (tests check that this lists every key once).
FLAT_KEYS: tuple[str, ...] = tuple(
    """
    factorized mutual_information masks task_embedding baseline_tokens deter stoch classes hidden units layers
    encoder cnn_depth image_size task_dim token_dim unimix transition_inputs posterior_tokens reward_bins
    obs_normalize symlog_obs block_features rep_scale trans_scale mi_scale sparsity_scale kl_dyn kl_rep
    free_bits post_entropy sparsity_rate sparsity_warmup mine_hidden mine_past mine_features mine_updates
    mine_samples mine_lr mine_ma_rate mine_optimize_after mine_maximize_after mine_minimize_after
    mi_anneal_steps lr eps grad_clip batch_size batch_length actor_layers actor_units horizon imag_starts
    discount return_lambda actor_entropy actor_lr critic_lr critic_ema critic_slow_reg return_norm_decay
    actor_min_std actor_max_std train_ratio prefill replay_capacity eval_episodes_per_task
    adapt_sparsity_rate task_map_scale steps episodes eval_episodes episode_length imagine_horizon fit_size
    eval_size process_seed log_every eval_every checkpoint_every device seed eval_seed gate_init gate_lr
    mine_max_input snapshot_every process_config actor_grad initial_state action_bound actor_detach_input
    critic_replay return_norm behavior_eps behavior_grad_clip eval_policy mae_patch mae_dim mae_depth mae_heads
    mae_mask_ratio mae_decoder_dim mae_decoder_depth mae_decoder_heads mae_early_conv mae_reward
    mae_loss_patches mae_pixel_norm mae_frames vit_dim vit_depth vit_heads vit_decoder_depth adapt_vit mae_lr
    mae_warmup mae_weight_decay mae_grad_clip advantage_norm mae_pretrain_updates mae_batch mae_batch_length
    """.split()
)


#: keys added to the config after its first layout that change what is learned, each at the value
#: that reproduces the behaviour without it (its default): a saved config that lacks one ran at that
#: value (``wm3c migrate`` fills it in), and the agent's stamp names one only at another value, so
#: that a run's stamp does not change when a key is added
ADDED_KEYS: dict[str, Any] = {
    "gate_init": 1.0,
    "gate_lr": None,
    "mine_max_input": "features",
    "actor_grad": "reinforce",
    "initial_state": "zeros",
    "action_bound": "clamp",
    "actor_detach_input": False,
    "critic_replay": 0.0,
    "return_norm": "shared",
    "advantage_norm": "none",
    "behavior_eps": None,
    "behavior_grad_clip": None,
    "eval_policy": "mode",
    # the MAE's keys (read only by encoder mae, which no older run has): unstamped at their defaults
    **{
        f.name: f.default
        for f in dataclasses.fields(ModelConfig) + dataclasses.fields(OptimConfig)
        if f.name.startswith(("mae_", "vit_")) or f.name == "adapt_vit"
    },
}


def _suggest(key: str, candidates: list[str]) -> str:
    close = difflib.get_close_matches(key, candidates, n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


def nest_keys(
    data: Mapping[str, Any], sections: Mapping[str, type] = SECTIONS, what: str = "WM3C config"
) -> dict[str, dict[str, Any]]:
    """``data`` by section: ``{"deter": 8, "run": {"seed": 1}}`` -> ``{"model": {"deter": 8}, "run": {"seed": 1}}``.

    A top-level key is a section name (its value a mapping of that section's keys), a dotted
    ``section.key``, or a key by itself, which goes to the one section that has it. Unknown keys, a
    key of two sections given by itself (write it dotted), a key given twice and a section given a
    plain value are :class:`ConfigError`\\ s naming the key.
    """
    if not isinstance(data, Mapping):
        raise ConfigError(f"expected a mapping of {what} keys, got {type(data).__name__}")
    owners = _owners(sections)
    dotted = [f"{s}.{f.name}" for s, cls in sections.items() for f in dataclasses.fields(cls)]
    out: dict[str, dict[str, Any]] = {}

    def put(section: str, key: str, value: Any) -> None:
        if key in out.setdefault(section, {}):
            raise ConfigError(f"{what} key {section}.{key} is given twice (by itself and in section {section})")
        out[section][key] = value

    for key, value in data.items():
        key = str(key)
        if "." in key:  # "section.key": as {"section": {"key": value}}
            key, sub = key.split(".", 1)
            value = {sub: value}
        if key in sections:
            if not isinstance(value, Mapping):
                shown = getattr(value, "text", value)  # a command-line value: as typed
                raise ConfigError(
                    f"{what}: {key!r} is a section; give its keys as {key}.KEY=VALUE (or a mapping), got {shown!r}"
                )
            allowed = [f.name for f in dataclasses.fields(sections[key])]
            for sub, sub_value in value.items():
                sub = str(sub)
                if sub not in allowed:
                    home = owners.get(sub)
                    hint = (
                        f"; {sub} is a key of {' and '.join(home)} ({', '.join(f'{h}.{sub}' for h in home)})"
                        if home
                        else _suggest(sub, allowed)
                    )
                    raise ConfigError(f"unknown {what} key {key}.{sub}{hint}; section {key} has: {', '.join(allowed)}")
                put(key, sub, sub_value)
        elif key in owners:
            if len(owners[key]) > 1:
                choices = " or ".join(f"{s}.{key}" for s in owners[key])
                raise ConfigError(
                    f"{what} key {key!r} is ambiguous (in sections {', '.join(owners[key])}): write {choices}"
                )
            put(owners[key][0], key, value)
        else:
            listing = "; ".join(f"{s}: {', '.join(f.name for f in dataclasses.fields(c))}" for s, c in sections.items())
            raise ConfigError(
                f"unknown {what} key {key!r}{_suggest(key, [*owners, *dotted])}; allowed, each by itself or as "
                f"section.key: {listing}"
            )
    return out


def wm3c_config_from_dict(data: Mapping[str, Any]) -> WM3CConfig:
    """A config from a dict by sections, of keys by themselves or mixed (:func:`nest_keys`)."""
    return config_from_dict(WM3CConfig, nest_keys(data))


def config_mismatch(expected: Mapping[str, Any], saved: Mapping[str, Any], ignore_keys=()) -> list[str]:
    """Dotted keys whose values differ between config dicts ``expected`` and ``saved`` (both by
    sections), except ``ignore_keys`` (dotted)."""
    return [k for k in config_diff(dict(expected), dict(saved)) if k not in ignore_keys]


def load_wm3c_config(preset: str = "tiny", overrides=None) -> WM3CConfig:
    """Preset ``preset`` of ``presets.yaml`` with ``overrides`` (``["k=v", "section.k=v", ...]`` or a mapping).

    A preset's ``base:`` is merged section by section (:func:`agents.common.load_presets`), then the
    overrides, key by key.
    """
    presets = load_presets(PRESETS_FILE)
    if preset not in presets:
        raise ConfigError(f"unknown preset {preset!r}; known: {', '.join(presets)}")
    try:
        data = nest_keys(presets[preset])
    except ConfigError as err:
        raise ConfigError(f"{PRESETS_FILE.name}, preset {preset!r}: {err}") from None
    for section, values in nest_keys(parse_overrides(overrides)).items():
        data[section] = {**data.get(section, {}), **values}
    return config_from_dict(WM3CConfig, data)


def resolve_encoder(cfg: WM3CConfig, obs_shape: tuple[int, ...]) -> WM3CConfig:
    """``cfg`` with ``model.encoder: auto`` resolved for observations of ``obs_shape``: ``cnn`` at the
    images' size for ``(H, H, C)`` images, ``mlp`` for ``(d,)`` vectors; any other encoder as it is.

    What a run writes (``config.yaml``, checkpoints) is the resolved config, so that a run of the
    ``auto`` default resumes and loads as one that named its encoder."""
    if cfg.model.encoder != "auto":
        return cfg
    shape = tuple(int(n) for n in obs_shape)
    if len(shape) == 1:
        return cfg.replace({"model.encoder": "mlp"})
    if len(shape) == 3 and shape[0] == shape[1]:
        return cfg.replace({"model.encoder": "cnn", "model.image_size": shape[0]})
    raise ConfigError(
        f"model.encoder auto reads (d,) vectors (mlp) or square (H, H, C) images (cnn); got observations of "
        f"shape {shape}: set model.encoder (and image_size) for them"
    )
