"""CompSynth's public names: the paper's synthetic process, its environment and batch rollouts.

``compenv.synthetic.rollouts(...)``, ``compenv.synthetic.CompSynthEnv`` and the process constants
are read from here; the code lives in :mod:`compenv.envs.synthetic`. ``CompSynth/<task>-v0`` ids
are registered with this module's ``CompSynthEnv`` as their entry point.
"""

from __future__ import annotations

from compenv.envs.synthetic import (
    COMPONENT_DIM,
    COMPONENT_SLICES,
    COMPONENTS,
    CONTROLLED_BY,
    DEFAULT_LENGTH,
    DRAWS_PER_STEP,
    FAMILY,
    LANGUAGE_COMPONENTS,
    LATENT_DIM,
    N_ACTIONS,
    N_TOKEN_VALUES,
    NOISE_DTYPE,
    OBS_BOUND,
    OBS_DIM,
    POLICIES,
    SHIFT_MAX_CONDITION,
    Assumption5Check,
    CompSynthEnv,
    Rollouts,
    SynthConfig,
    SynthProcess,
    check_assumption5,
    get_process,
    latent_blocks,
    rollouts,
    smooth_leaky_relu,
    task_name,
)

__all__ = [
    "COMPONENT_DIM",
    "COMPONENT_SLICES",
    "COMPONENTS",
    "CONTROLLED_BY",
    "DEFAULT_LENGTH",
    "DRAWS_PER_STEP",
    "FAMILY",
    "LANGUAGE_COMPONENTS",
    "LATENT_DIM",
    "N_ACTIONS",
    "N_TOKEN_VALUES",
    "NOISE_DTYPE",
    "OBS_BOUND",
    "OBS_DIM",
    "POLICIES",
    "SHIFT_MAX_CONDITION",
    "Assumption5Check",
    "CompSynthEnv",
    "Rollouts",
    "SynthConfig",
    "SynthProcess",
    "check_assumption5",
    "get_process",
    "latent_blocks",
    "rollouts",
    "smooth_leaky_relu",
    "task_name",
]
