"""Agent-agnostic pieces shared by every agent: configs, run folders and logs, checkpoints, plots.

Written once here, used by WM3C and MT-SAC alike (DESIGN.md: one config loader, one checkpoint
format). Nothing here knows about a particular agent; torch is imported only when a checkpoint or
a TensorBoard log is written.
"""

from agents.common.checkpoint import (
    CheckpointError,
    load_checkpoint,
    restore_rng_state,
    rng_state,
    save_checkpoint,
    seed_rngs,
)
from agents.common.config import (
    ConfigError,
    config_diff,
    config_from_dict,
    config_to_dict,
    load_config,
    load_presets,
    parse_overrides,
    require_at_least,
)
from agents.common.plots import plot_curves
from agents.common.run import MetricLogger, RunDir, RunDirError, resume_mismatch

__all__ = [
    "CheckpointError",
    "ConfigError",
    "MetricLogger",
    "RunDir",
    "RunDirError",
    "resume_mismatch",
    "config_diff",
    "config_from_dict",
    "config_to_dict",
    "load_checkpoint",
    "load_config",
    "load_presets",
    "parse_overrides",
    "plot_curves",
    "require_at_least",
    "restore_rng_state",
    "rng_state",
    "save_checkpoint",
    "seed_rngs",
]
