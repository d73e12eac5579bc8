"""WM3C: the paper's composable world model (factorized RSSM, token and task conditioning, MINE, masks).

- :mod:`agents.wm3c.config`: the config dataclass, by sections, and ``presets.yaml`` (paper, small,
  tiny, synthetic, control, state).
- :mod:`agents.wm3c.world_model`: :class:`WorldModel` (how blocks are read out: its module doc).
- :mod:`agents.wm3c.masks`: gated sparsity masks, the sparsity ratio, the cosine schedule.
- :mod:`agents.wm3c.mine`: MINE estimators for the MI constraints.
- :mod:`agents.wm3c.fit`: the offline fit of the world model on fixed sequences.
- :mod:`agents.wm3c.identify`: the CompSynth identification experiment (``wm3c identify``).
- :mod:`agents.wm3c.pretrain`: offline pretraining on Meta-World pixels (``wm3c pretrain``).
- :mod:`agents.wm3c.intervene`: latent interventions on a trained run (``wm3c intervene``).
"""

from agents.wm3c.config import PRESETS_FILE, WM3CConfig, load_wm3c_config
from agents.wm3c.world_model import State, WorldModel, categorical_kl

__all__ = ["PRESETS_FILE", "State", "WM3CConfig", "WorldModel", "categorical_kl", "load_wm3c_config"]
