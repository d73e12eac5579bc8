"""WM3C's replay: whole episodes, sampled as sequences that never cross an episode boundary.

Each episode is stored once, as it was observed: ``obs (L+1, ...)`` in the env's own dtype (uint8
frames stay uint8, one copy per step), ``prev_action (L+1, A)`` (``a_{t-1}``, zero at the first
step), ``reward (L+1,)`` (received on arriving at ``o_t``), ``cont (L+1,)`` (0 only after a real
termination) as uint8, and the episode's task id and token ids once. A batch picks a task
uniformly among those stored (sampling balanced across tasks, whatever their episode counts),
an episode of it uniformly and a window of ``batch_length`` steps inside it; the model's state is
reset at the window's first step (``is_first``).

Episodes can be written to a folder as they complete (one ``.npz`` each, atomically) so that a
resumed run gets its replay back (:meth:`EpisodeReplay.load`).
"""

from __future__ import annotations

import io
import os
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from compenv.io import atomic_write_bytes

__all__ = ["Episode", "EpisodeBuilder", "EpisodeReplay"]


@dataclass
class Episode:
    """One complete episode (see the module doc for the fields' conventions)."""

    obs: np.ndarray
    prev_action: np.ndarray
    reward: np.ndarray
    cont: np.ndarray
    task: int
    tokens: np.ndarray

    def __len__(self) -> int:
        """Stored steps (observations), ``L + 1`` for an episode of ``L`` actions."""
        return len(self.obs)

    @property
    def nbytes(self) -> int:
        return sum(a.nbytes for a in (self.obs, self.prev_action, self.reward, self.cont, self.tokens))

    def to_bytes(self) -> bytes:
        buf = io.BytesIO()
        np.savez(
            buf,
            obs=self.obs,
            prev_action=self.prev_action,
            reward=self.reward,
            cont=self.cont,
            task=np.int64(self.task),
            tokens=self.tokens,
        )
        return buf.getvalue()

    @classmethod
    def from_file(cls, path: str | os.PathLike) -> Episode:
        with np.load(path) as data:
            return cls(
                data["obs"], data["prev_action"], data["reward"], data["cont"], int(data["task"]), data["tokens"]
            )


class EpisodeReplay:
    """Complete episodes per task, at most ``capacity`` steps in all (the oldest episode goes first)."""

    def __init__(self, capacity: int, folder: str | os.PathLike | None = None):
        if capacity < 1:
            raise ValueError(f"replay capacity must be >= 1 step, got {capacity}")
        self.capacity = int(capacity)
        self.folder = Path(folder) if folder is not None else None
        self.episodes: dict[int, list[Episode]] = {}
        self._order: deque[tuple[int, Episode]] = deque()
        self.steps = 0  # stored steps
        self.added = 0  # episodes ever added (the file index of the next one)

    def __len__(self) -> int:
        return len(self._order)

    @property
    def tasks(self) -> list[int]:
        return sorted(t for t, eps in self.episodes.items() if eps)

    def bytes_per_step(self) -> float:
        """Memory per stored step (frames, actions, rewards, flags and the per-episode ids)."""
        total = sum(ep.nbytes for _, ep in self._order)
        return total / max(1, self.steps)

    def add(self, episode: Episode, write: bool = True) -> None:
        """Store ``episode`` (and, with a folder, write it to ``folder/NNNNNNN.npz`` atomically)."""
        if len(episode) < 2:
            return
        if write and self.folder is not None:
            self.folder.mkdir(parents=True, exist_ok=True)
            atomic_write_bytes(self.folder / f"{self.added:07d}.npz", episode.to_bytes())
        self.added += 1
        self.episodes.setdefault(episode.task, []).append(episode)
        self._order.append((episode.task, episode))
        self.steps += len(episode)
        while self.steps > self.capacity and len(self._order) > 1:
            task, old = self._order.popleft()
            self.episodes[task].remove(old)
            self.steps -= len(old)

    def load(self, count: int) -> None:
        """Read back the first ``count`` episodes written to the folder (files beyond are removed:
        they came after the checkpoint being resumed)."""
        if self.folder is None or not self.folder.exists():
            if count:
                raise FileNotFoundError(f"the run's replay folder is missing; {count} episodes were expected")
            return
        files = sorted(self.folder.glob("*.npz"))
        for path in files:
            index = int(path.stem)
            if index < count:
                self.add(Episode.from_file(path), write=False)
            else:
                path.unlink()
        if self.added != count:
            raise FileNotFoundError(f"the run's replay folder holds {self.added} of the {count} episodes expected")

    def sample(self, batch_size: int, length: int, rng: np.random.Generator, device="cpu") -> dict[str, torch.Tensor]:
        """``batch_size`` windows of ``length`` steps, each inside one episode, tasks drawn uniformly."""
        tasks = self.tasks
        if not tasks:
            raise ValueError("the replay is empty")
        pick = rng.integers(len(tasks), size=batch_size)
        cols = {k: [] for k in ("obs", "prev_action", "reward", "cont")}
        task_ids, tokens = [], []
        for i in pick:
            eps = self.episodes[tasks[i]]
            ep = eps[int(rng.integers(len(eps)))]
            if len(ep) < length:
                raise ValueError(f"batch_length {length} exceeds a stored episode's {len(ep)} steps")
            start = int(rng.integers(len(ep) - length + 1))
            for k in cols:
                cols[k].append(getattr(ep, k)[start : start + length])
            task_ids.append(ep.task)
            tokens.append(ep.tokens)
        batch = {k: torch.as_tensor(np.stack(v)) for k, v in cols.items()}
        batch["cont"] = batch["cont"].float()
        batch["is_first"] = torch.zeros(batch_size, length)
        batch["is_first"][:, 0] = 1.0
        batch["task"] = torch.as_tensor(np.asarray(task_ids, dtype=np.int64))
        batch["tokens"] = torch.as_tensor(np.stack(tokens).astype(np.int64))
        return {k: v.to(device) for k, v in batch.items()}


class EpisodeBuilder:
    """Collects the steps of the running episode of each sub-env of a vector env."""

    def __init__(self, n_envs: int, action_dim: int, tasks: list[int], tokens: np.ndarray):
        self.n, self.action_dim = n_envs, action_dim
        self.tasks, self.tokens = list(tasks), np.asarray(tokens, dtype=np.int64)
        self._steps: list[list[tuple]] = [[] for _ in range(n_envs)]

    @staticmethod
    def _obs(obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs)
        return obs.astype(np.float32) if obs.dtype.kind == "f" else obs.copy()  # frames stay uint8

    def first(self, i: int, obs: np.ndarray) -> None:
        self._steps[i] = [(self._obs(obs), np.zeros(self.action_dim, np.float32), 0.0, 1)]

    def step(self, i: int, obs: np.ndarray, action: np.ndarray, reward: float, terminated: bool) -> None:
        self._steps[i].append((self._obs(obs), np.asarray(action, np.float32), float(reward), 0 if terminated else 1))

    def finish(self, i: int) -> Episode:
        steps = self._steps[i]
        self._steps[i] = []
        obs, act, rew, cont = zip(*steps, strict=True)
        return Episode(
            np.stack(obs),
            np.stack(act),
            np.asarray(rew, np.float32),
            np.asarray(cont, np.uint8),
            self.tasks[i],
            self.tokens[i],
        )
