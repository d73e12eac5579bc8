"""Read a dataset of ``compenv dataset record``: Minari's dataset, its episodes with their task and
tokens decoded, and a summary (``compenv dataset load``)."""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from compenv.datasets.record import DATA_FOLDER, FORMAT_VERSION, METADATA_KEY, DatasetError

__all__ = ["Episode", "data_path", "episodes", "load", "metadata", "summary"]


def data_path(path: str | os.PathLike) -> Path:
    """The folder of a dataset's files: ``path/data`` for a dataset folder (what ``--out`` names),
    or ``path`` itself when it holds Minari's ``metadata.json``."""
    path = Path(path)
    if not path.exists():
        raise DatasetError(f"no dataset at {str(path)!r}: the path does not exist")
    for candidate in (path / DATA_FOLDER, path):
        if (candidate / "metadata.json").is_file():
            return candidate
    raise DatasetError(
        f"{str(path)!r} is not a Minari dataset: neither it nor {str(path / DATA_FOLDER)!r} holds metadata.json"
    )


def load(path: str | os.PathLike) -> Any:
    """The Minari dataset (``minari.MinariDataset``) recorded at ``path`` (a ``--out`` folder)."""
    from minari import MinariDataset

    folder = data_path(path)
    try:
        return MinariDataset(folder)
    except Exception as err:
        raise DatasetError(f"{str(folder)!r}: Minari cannot read it ({type(err).__name__}: {err})") from err


def metadata(dataset: Any) -> dict[str, Any]:
    """What compenv recorded about a dataset (split, phase, tasks in ``task_id`` order, agent, seed,
    env settings): the ``compenv`` entry of its Minari metadata."""
    meta = dataset.storage.metadata.get(METADATA_KEY)
    if isinstance(meta, str):  # a back end that keeps nested metadata as JSON text
        meta = json.loads(meta)
    if not isinstance(meta, dict):
        raise DatasetError(
            f"{str(dataset.storage.data_path)!r} is a Minari dataset but not one of compenv (no {METADATA_KEY!r} "
            "metadata): record it with `compenv dataset record`"
        )
    version = meta.get("format_version")
    if not isinstance(version, int) or version > FORMAT_VERSION:
        raise DatasetError(
            f"{str(dataset.storage.data_path)!r} has compenv dataset format {version!r}; this compenv reads "
            f"format {FORMAT_VERSION} and older: upgrade compenv"
        )
    return meta


def _text(values: Any) -> list[str]:
    return [v.decode() if isinstance(v, bytes) else str(v) for v in np.asarray(values).tolist()]


@dataclass(frozen=True)
class Episode:
    """One recorded episode: ``T`` steps, ``T + 1`` observations (the reset's first).

    ``success[t]`` is the env's success flag after action ``t``; ``solved`` whether it was ever set.
    """

    id: int
    task: str
    task_id: int
    verb: str
    object: str
    token_ids: np.ndarray
    observations: Any
    actions: np.ndarray
    rewards: np.ndarray
    terminations: np.ndarray
    truncations: np.ndarray
    success: np.ndarray
    seed: int | None

    def __len__(self) -> int:
        return len(self.rewards)

    @property
    def solved(self) -> bool:
        return bool(self.success.any())


def episodes(dataset: Any, indices: Any = None) -> Iterator[Episode]:
    """The dataset's episodes (all, or those of ``indices``) with their task and tokens decoded."""
    metadata(dataset)
    ids = list(dataset.episode_indices if indices is None else indices)
    seeds = [m.get("seed") for m in dataset.storage.get_episode_metadata(ids)]
    for seed, ep in zip(seeds, dataset.iterate_episodes(ids), strict=True):
        infos = ep.infos
        tasks = _text(infos["task"])
        if len(set(tasks)) != 1:
            raise DatasetError(
                f"episode {ep.id} of {str(dataset.storage.data_path)!r} holds several tasks: {sorted(set(tasks))}"
            )
        yield Episode(
            id=int(ep.id),
            task=tasks[0],
            task_id=int(np.asarray(infos["task_id"])[0]),
            verb=_text(infos["verb"])[0],
            object=_text(infos["object"])[0],
            token_ids=np.asarray(infos["token_ids"])[0].astype(np.int64),
            observations=ep.observations,
            actions=np.asarray(ep.actions),
            rewards=np.asarray(ep.rewards),
            terminations=np.asarray(ep.terminations),
            truncations=np.asarray(ep.truncations),
            success=np.asarray(infos["success"], dtype=bool)[1:],
            seed=None if seed is None else int(seed),
        )


def _bytes(folder: Path) -> int:
    return sum(f.stat().st_size for f in folder.rglob("*") if f.is_file())


def summary(dataset: Any, progress: bool = False) -> dict[str, Any]:
    """Episodes, steps, per-task episodes and success rate (an episode succeeds when its success flag
    was ever set), bytes on disk and per step, and what compenv recorded about the dataset."""
    from tqdm import tqdm

    meta = metadata(dataset)
    per_task: dict[str, dict[str, int]] = {name: {"episodes": 0, "steps": 0, "solved": 0} for name in meta["tasks"]}
    for ep in tqdm(episodes(dataset), total=dataset.total_episodes, desc="read", disable=not progress):
        row = per_task.setdefault(ep.task, {"episodes": 0, "steps": 0, "solved": 0})
        row["episodes"] += 1
        row["steps"] += len(ep)
        row["solved"] += int(ep.solved)
    n_episodes = sum(r["episodes"] for r in per_task.values())
    steps = sum(r["steps"] for r in per_task.values())
    size = _bytes(Path(dataset.storage.data_path))
    return {
        "path": str(dataset.storage.data_path),
        "episodes": n_episodes,
        "steps": steps,
        "tasks": {
            name: {**row, "success_rate": row["solved"] / row["episodes"] if row["episodes"] else float("nan")}
            for name, row in per_task.items()
        },
        "success_rate": sum(r["solved"] for r in per_task.values()) / n_episodes if n_episodes else float("nan"),
        "bytes": size,
        "bytes_per_step": size / steps if steps else float("nan"),
        "observation_space": str(dataset.observation_space),
        "data_format": dataset.storage.metadata.get("data_format"),
        "jpeg_encoding": bool(dataset.storage.metadata.get("jpeg_encoding", True)),
        **{key: meta[key] for key in ("split", "phase", "agent", "seed", "obs_mode", "env_kwargs", "max_steps")},
    }
