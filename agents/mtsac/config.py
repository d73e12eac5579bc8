"""MT-SAC's configuration: one dataclass, filled from ``presets.yaml`` plus ``--set key=value`` overrides."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from agents.common import require_at_least

PRESETS_FILE = Path(__file__).with_name("presets.yaml")
PRESETS = ("paper", "small", "tiny", "state")
OBS_MODES = ("pixels", "state")


@dataclass
class EncoderConfig:
    """The observation encoder (pixels: SAC-AE/DrQ-style convs; state: an MLP) and the token embedding."""

    channels: int = 32  # pixels: filters of every conv layer
    layers: int = 4  # pixels: 3x3 convs, the first with stride 2, the others stride 1
    features_dim: int = 50  # pixels: features after Linear + LayerNorm + tanh
    state_layers: list[int] = field(default_factory=list)  # state: MLP widths on the 39 floats ([]: as they are)
    # the multi-hot tokens (verb, object) go through Linear -> this many features; 0: the policy gets no
    # task input (with one task, SB3's SAC on the bare state: the tokens are a constant there)
    token_dim: int = 16

    def __post_init__(self) -> None:
        require_at_least(self, 1, ("channels", "layers", "features_dim"), prefix="encoder.")
        require_at_least(self, 0, ("token_dim",), prefix="encoder.")
        if any(w < 1 for w in self.state_layers):
            raise ValueError(f"encoder.state_layers must be positive widths, got {self.state_layers}")


#: config keys that shape only one observation mode's policy (left out of the other's ``describe()``)
PIXEL_ONLY_KEYS = frozenset({"size", "aug_pad", "encoder.channels", "encoder.layers", "encoder.features_dim"})
STATE_ONLY_KEYS = frozenset({"encoder.state_layers"})


@dataclass
class MTSACConfig:
    """Everything a run of MT-SAC depends on (written to the run folder, checked on resume)."""

    split: str = "wm3c"
    train_tasks: list[str] | None = None  # None: every train task of the split
    test_tasks: list[str] | None = None  # None: every test task of the split (final report, adapt-all)
    obs_mode: Literal["pixels", "state"] = "pixels"  # what the policy sees beside the tokens
    size: int = 64  # pixels: observation image is size x size
    action_repeat: int = 2
    vectorization_mode: Literal["sync", "async"] = "sync"
    steps: int = 5_000_000  # environment steps, summed over the tasks
    buffer_size: int = 1_000_000  # transitions, summed over the tasks
    batch_size: int = 512
    learning_starts: int = 10_000  # environment steps of uniform random actions before the first update
    train_freq: int = 1  # vector steps (one step of every task) between updates
    gradient_steps: int = 1  # updates each time (-1: one per env step, i.e. one per task and vector step)
    lr: float = 3e-4  # actor, critic and encoder
    alpha_lr: float = 1e-4
    init_temperature: float = 0.1
    per_task_temperature: bool = True  # one entropy temperature per task (MT-SAC); false: one shared
    gamma: float = 0.99
    tau: float = 0.01
    hidden: list[int] = field(default_factory=lambda: [1024, 1024])
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    aug_pad: int = 4  # pixels: random shift of up to this many pixels (0: no augmentation)
    seed: int = 0
    # the protocol's evaluation seed (periodic and final evaluations): the same episodes for every
    # training seed and agent (paired), the training seed recorded as the report's run id
    eval_seed: int = 0
    torch_threads: int = 1  # CPU threads of torch (0: torch's default); rendering needs the other cores
    log_every: int = 1_000  # environment steps
    eval_every: int = 100_000  # environment steps (0: only at the end)
    eval_episodes: int = 1  # per task, at each periodic evaluation
    final_eval_episodes: int = 10  # per task, in the final report
    checkpoint_every: int = 100_000  # environment steps
    save_replay: bool = True  # keep the replay buffer beside the checkpoint, so that --resume is exact
    adapt_learning_starts: int = 1_000  # random steps at the start of each adaptation
    adapt_buffer_size: int = 250_000

    def __post_init__(self) -> None:
        positive = ("size", "action_repeat", "steps", "buffer_size", "batch_size", "train_freq")
        require_at_least(self, 1, positive)
        if self.gradient_steps < 1 and self.gradient_steps != -1:
            raise ValueError(f"gradient_steps must be >= 1, or -1 (one per env step), got {self.gradient_steps}")
        non_negative = ("torch_threads", "learning_starts", "log_every", "eval_every", "checkpoint_every", "aug_pad")
        require_at_least(self, 0, non_negative)
        if not 0 < self.tau <= 1:
            raise ValueError(f"tau must be in (0, 1], got {self.tau}")
        if not 0 <= self.gamma < 1:
            raise ValueError(f"gamma must be in [0, 1), got {self.gamma}")
        if self.init_temperature <= 0:
            raise ValueError(f"init_temperature must be > 0, got {self.init_temperature}")
        if not self.hidden or any(h < 1 for h in self.hidden):
            raise ValueError(f"hidden must be a non-empty list of positive widths, got {self.hidden}")
        if self.obs_mode == "pixels" and self.aug_pad * 2 >= self.size:
            raise ValueError(f"aug_pad={self.aug_pad} is too large for size={self.size}")
