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

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

#: the package's names and the module each comes from, imported on first use (PEP 562), so that
#: ``wm3c --help`` and the command line's usage errors do not wait for torch
_EXPORTS = {
    "PRESETS_FILE": "agents.wm3c.config",
    "WM3CConfig": "agents.wm3c.config",
    "load_wm3c_config": "agents.wm3c.config",
    "State": "agents.wm3c.world_model",
    "WorldModel": "agents.wm3c.world_model",
    "categorical_kl": "agents.wm3c.world_model",
}

__all__ = ["PRESETS_FILE", "State", "WM3CConfig", "WorldModel", "categorical_kl", "load_wm3c_config"]

if TYPE_CHECKING:
    from agents.wm3c.config import PRESETS_FILE, WM3CConfig, load_wm3c_config
    from agents.wm3c.world_model import State, WorldModel, categorical_kl


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module 'agents.wm3c' has no attribute {name!r}")
    value = getattr(importlib.import_module(_EXPORTS[name]), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_EXPORTS})
