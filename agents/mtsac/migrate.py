"""MT-SAC's older layouts, for ``mtsac migrate`` (:mod:`agents.common.migrate`).

- configs written before ``obs_mode`` existed are of pixel runs (``obs_mode: pixels``);
- format-1 checkpoints pickled the policy's Gymnasium spaces: their inert records become
  :func:`agents.mtsac.spaces.space_to_data`'s form;
- a ``replay.npz`` written before the observation arrays were renamed holds ``pixels``,
  ``final_pixels`` and ``pending_pixels``: they become ``observations``, ``final_observations`` and
  ``pending_observations``.
"""

from __future__ import annotations

import io
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from agents.common.checkpoint import CheckpointError
from agents.common.config import config_from_dict, config_to_dict
from agents.common.migrate import AgentMigration, LegacyObject
from agents.mtsac.config import MTSACConfig
from agents.mtsac.model import AGENT
from agents.mtsac.spaces import ALLOWED, space_to_data

__all__ = ["MIGRATION", "upgrade_config"]

#: The values of keys that configs written before them lack: the behaviour those runs had.
OLDER_VALUES: dict[str, Any] = {"obs_mode": "pixels"}
#: The replay arrays' older names, by their current ones.
OLDER_REPLAY_NAMES = {name: name.replace("observations", "pixels") for name in
                      ("observations", "final_observations", "pending_observations")}  # fmt: skip


def upgrade_config(saved: Mapping[str, Any]) -> dict[str, Any]:
    """A saved MT-SAC config of any layout as the current one writes it (every key, checked)."""
    return config_to_dict(config_from_dict(MTSACConfig, {**OLDER_VALUES, **saved}))


def _space(record: LegacyObject) -> spaces.Space:
    """The Gymnasium space a format-1 checkpoint pickled, rebuilt from its inert record."""
    state = record.state if isinstance(record.state, dict) else {}
    kind = record.name.rsplit(".", 1)[-1]
    if kind == "Box":
        return spaces.Box(np.asarray(state["low"]), np.asarray(state["high"]), dtype=state["dtype"])
    if kind == "MultiDiscrete":
        start = state.get("start")
        start = None if start is None else np.asarray(start)
        return spaces.MultiDiscrete(np.asarray(state["nvec"]), dtype=state["dtype"], start=start)
    if kind == "Discrete":
        return spaces.Discrete(int(state["n"]), start=int(state.get("start", 0)))
    if kind == "Dict":
        return spaces.Dict({key: _space(sub) for key, sub in state["spaces"].items()})
    raise CheckpointError(f"the checkpoint records a space of {record.name!r}; allowed: {ALLOWED}")


def upgrade_extra(extra: dict[str, Any]) -> dict[str, Any]:
    """A format-1 checkpoint's ``extra`` with its pickled spaces as data."""
    return {k: space_to_data(_space(v)) if isinstance(v, LegacyObject) else v for k, v in extra.items()}


def upgrade_files(folder: Path, config: Mapping[str, Any]) -> dict[str, bytes]:
    """``replay.npz`` with the current array names, when it has the older ones."""
    path = folder / "replay.npz"
    if not path.exists():
        return {}
    with np.load(path, allow_pickle=False) as data:
        arrays = {name: data[name] for name in data.files}
    renamed = {new: old for new, old in OLDER_REPLAY_NAMES.items() if old in arrays and new not in arrays}
    if not renamed:
        return {}
    for new, old in renamed.items():
        arrays[new] = arrays.pop(old)
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    return {path.name: buffer.getvalue()}


MIGRATION = AgentMigration(AGENT, upgrade_config, upgrade_extra, upgrade_files)
