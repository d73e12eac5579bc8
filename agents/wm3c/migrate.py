"""WM3C's older layouts, for ``wm3c migrate`` (:mod:`agents.common.migrate`).

- the flat config (every key at the top of ``config.yaml`` and of checkpoint configs, before the
  sections) becomes the config by sections;
- a saved config that lacks a key of :data:`agents.wm3c.config.ADDED_KEYS` gets it at the value
  that run had;
- an ``identification.json`` (``wm3c identify``) without its run's ``config``, or one that lacks
  such keys in it, gets them (``wm3c summarize`` groups runs by it); one without ``process_seed``
  or ``block_features`` was of draw 0, scored on the probabilities (``probs``).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from agents.common.config import config_to_dict
from agents.common.migrate import AgentMigration
from agents.wm3c.config import ADDED_KEYS, nest_keys, wm3c_config_from_dict
from agents.wm3c.fit import AGENT

__all__ = ["MIGRATION", "upgrade_config"]

#: the keys an ``identification.json`` of an early ``wm3c identify`` lacks, at the values it ran with
OLDER_SUMMARY = {"process_seed": 0, "block_features": "probs"}


def upgrade_config(saved: Mapping[str, Any]) -> dict[str, Any]:
    """A saved WM3C config (flat or by sections, with or without the added keys) as the current
    layout writes it: by sections, every key, checked."""
    nested = {section: dict(values) for section, values in nest_keys(saved).items()}
    for section, values in nest_keys(ADDED_KEYS).items():
        nested.setdefault(section, {})
        for key, value in values.items():
            nested[section].setdefault(key, value)
    return config_to_dict(wm3c_config_from_dict(nested))


def upgrade_files(folder: Path, config: Mapping[str, Any]) -> dict[str, bytes]:
    """``identification.json`` with its run's flat ``config`` complete and the keys of :data:`OLDER_SUMMARY`,
    when it lacks any."""
    path = folder / "identification.json"
    if not path.exists():
        return {}
    summary = json.loads(path.read_text())
    flat = wm3c_config_from_dict(config).flat()
    saved = summary.get("config")
    complete = flat if saved is None else {**{k: v for k, v in ADDED_KEYS.items() if k not in saved}, **saved}
    new = {**OLDER_SUMMARY, **summary, "config": complete}
    if new == summary:
        return {}
    return {path.name: (json.dumps(new, indent=2) + "\n").encode()}


MIGRATION = AgentMigration(AGENT, upgrade_config, files=upgrade_files)
