"""CompSynth: the WM3C paper's synthetic compositional process, whose true latent state is known.

The process follows the paper's equations 1-2 and the assumptions of its theorem 1 (section
"Synthetic Data", appendix "Numerical Simulation"):

- the latent ``s_t`` has 6 dimensions, three components ``c1, c2, c3`` of 2 dimensions each;
  component ``c_i`` is controlled by the language component ``l_i`` (3 values each, 27 tasks);
- transition: ``c_{i,t} ~ N(mu_i(l_i, s_{t-1}, a_{t-1}), noise_std^2 I)``, ``mu_i`` a random MLP
  of the token's embedding (its own embedding layer, of a different size per component), of
  ``s_{t-1}`` and of the one-hot action; the noise is independent across dimensions given the
  parents (assumption 4), and the density is smooth and positive everywhere (assumptions 2-3);
- emission: ``[o_t, r_t] = g(s_t) + obs_noise_std * eps_t`` with ``g`` a smooth leaky-ReLU MLP of
  well-conditioned square weights (condition number checked), invertible from ``o_t`` alone
  (assumption 1; :meth:`SynthProcess.invert_observation` inverts it);
- the token changes the conditional density enough that assumption 5 holds:
  :func:`check_assumption5` measures it on the sampled process.

All parameters come from one ``process_seed``: the 27 tasks share one world and differ only in
their tokens. :class:`CompSynthEnv` is one task as a Gymnasium environment (made with
``privileged=True``, ``info["latent"]`` is the true ``s_t``); :func:`rollouts` generates many
episodes at once, in numpy, for offline training.

These are CompSynth's public names (``compenv.synthetic.rollouts(...)``); the code lives in the
modules of :mod:`compenv.envs.synthetic`. ``CompSynth/<task>-v0`` ids are registered with this
module's ``CompSynthEnv`` as their entry point.
"""

from __future__ import annotations

from compenv.envs.synthetic.assumption5 import Assumption5Check, check_assumption5
from compenv.envs.synthetic.config import (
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
    SynthConfig,
    latent_blocks,
    task_name,
)
from compenv.envs.synthetic.env import CompSynthEnv
from compenv.envs.synthetic.process import SynthProcess, get_process, smooth_leaky_relu
from compenv.envs.synthetic.rollouts import Rollouts, rollouts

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
