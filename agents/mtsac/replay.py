"""A task-balanced replay buffer that stores each frame (or state vector) once.

SB3's ``DictReplayBuffer`` keeps ``obs`` and ``next_obs`` as two full copies, so every image is
stored twice. Here sub-env ``e`` (one task) writes its steps to column ``e`` of a ring, and the
next observation of slot ``t`` is the observation of slot ``t + 1``, except at an episode's end,
where the final frame (the one before the reset) is kept in a small side store, and for the newest
transition, whose successor is not written yet (kept per env until the next step; before an env
reset that cuts an episode, :meth:`FrameReplayBuffer.truncate_last` ends it there as a truncation).

Sampling is task-balanced: each batch takes ``batch_size / n_tasks`` transitions of every task
(the remainder spread at random), so a task whose episodes are cheap never crowds out the others.
Samples carry the task (sub-env) index for the per-task entropy temperature; the policy never
sees it. The observation beside the tokens is ``pixels`` (uint8) or Meta-World's ``state``
(float32), whichever the observation space holds.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import BaseBuffer


class TaskReplaySamples(NamedTuple):
    """SB3's ``DictReplayBufferSamples`` fields, plus the task index of each sample."""

    observations: dict[str, th.Tensor]
    actions: th.Tensor
    next_observations: dict[str, th.Tensor]
    dones: th.Tensor
    rewards: th.Tensor
    task_indices: th.Tensor
    discounts: th.Tensor | None = None


class FrameReplayBuffer(BaseBuffer):
    """SB3 replay buffer for ``{"pixels", "tokens"}`` or ``{"state", "tokens"}`` observations storing
    each observation once (``observations``, ``final_observations`` and ``pending_observations``
    hold the pixels or states).

    ``buffer_size`` counts transitions over all sub-envs (as SB3's buffers do).
    """

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Dict,
        action_space: spaces.Box,
        *,
        device: th.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        min_episode_length: int = 50,
    ):
        super().__init__(buffer_size, observation_space, action_space, device, n_envs=n_envs)
        keys = set(observation_space.spaces) if isinstance(observation_space, spaces.Dict) else set()
        if keys not in ({"pixels", "tokens"}, {"state", "tokens"}):
            raise ValueError(
                f"FrameReplayBuffer needs a Dict space with 'pixels' or 'state', and 'tokens', got {observation_space}"
            )
        self.key = "pixels" if "pixels" in keys else "state"
        self.buffer_size = max(buffer_size // n_envs, 2)
        obs_space, token_space = observation_space[self.key], observation_space["tokens"]
        dtype = np.uint8 if self.key == "pixels" else np.float32
        self.observations = np.zeros((self.buffer_size, n_envs, *obs_space.shape), dtype=dtype)
        self.tokens = np.zeros((self.buffer_size, n_envs, len(token_space.nvec)), dtype=np.int16)
        self.actions = np.zeros((self.buffer_size, n_envs, self.action_dim), dtype=np.float32)
        self.rewards = np.zeros((self.buffer_size, n_envs), dtype=np.float32)
        self.dones = np.zeros((self.buffer_size, n_envs), dtype=np.float32)
        self.timeouts = np.zeros((self.buffer_size, n_envs), dtype=np.float32)
        self.handle_timeout_termination = handle_timeout_termination
        # final frames of episodes: slot -> index into the side store (-1: next frame is slot + 1)
        self.final_index = np.full((self.buffer_size, n_envs), -1, dtype=np.int32)
        # a slot whose final frame was overwritten in the side store (only with episodes shorter
        # than min_episode_length); never sampled
        self.orphaned = np.zeros((self.buffer_size, n_envs), dtype=bool)
        self.n_final = max(self.buffer_size // min_episode_length + 2, 4)
        self.final_observations = np.zeros((self.n_final, n_envs, *obs_space.shape), dtype=dtype)
        self.final_tokens = np.zeros((self.n_final, n_envs, len(token_space.nvec)), dtype=np.int16)
        self.final_owner = np.full((self.n_final, n_envs), -1, dtype=np.int64)  # the slot using each entry
        self._final_next = np.zeros(n_envs, dtype=np.int64)
        # the successor of the newest transition (slot pos - 1), until the next add writes it
        self.pending_observations = np.zeros((n_envs, *obs_space.shape), dtype=dtype)
        self.pending_tokens = np.zeros((n_envs, len(token_space.nvec)), dtype=np.int16)

    # ------------------------------------------------------------------ size
    @property
    def nbytes(self) -> int:
        """Bytes held by the buffer's arrays."""
        arrays = (
            self.observations,
            self.tokens,
            self.actions,
            self.rewards,
            self.dones,
            self.timeouts,
            self.final_index,
        )
        arrays += (self.orphaned,)
        side = (self.final_observations, self.final_tokens, self.final_owner, self.pending_observations)
        side += (self.pending_tokens,)
        return int(sum(a.nbytes for a in arrays + side))

    @property
    def bytes_per_transition(self) -> float:
        """Bytes of storage per transition slot, side stores included."""
        return self.nbytes / (self.buffer_size * self.n_envs)

    # ------------------------------------------------------------------ writing
    def add(  # type: ignore[override]
        self,
        obs: dict[str, np.ndarray],
        next_obs: dict[str, np.ndarray],
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        pos = self.pos
        self.observations[pos] = obs[self.key]
        self.tokens[pos] = obs["tokens"]
        self.actions[pos] = np.asarray(action).reshape(self.n_envs, self.action_dim)
        self.rewards[pos] = reward
        self.dones[pos] = done
        if self.handle_timeout_termination:
            self.timeouts[pos] = [info.get("TimeLimit.truncated", False) for info in infos]
        # the slot being overwritten may have owned a final frame: release the link
        self.final_index[pos] = -1
        self.orphaned[pos] = False
        for env in np.flatnonzero(np.asarray(done, dtype=bool)):
            self._store_final(pos, int(env), next_obs[self.key][env], next_obs["tokens"][env])
        self.pending_observations[:] = next_obs[self.key]
        self.pending_tokens[:] = next_obs["tokens"]
        self.pos += 1
        if self.pos == self.buffer_size:
            self.full = True
            self.pos = 0

    def _store_final(self, slot: int, env: int, observation: np.ndarray, tokens: np.ndarray) -> None:
        """Keep the final observation of the episode ending at ``slot`` of ``env`` in the side store."""
        k = int(self._final_next[env])
        self._final_next[env] = (k + 1) % self.n_final
        owner = self.final_owner[k, env]
        if owner >= 0 and self.final_index[owner, env] == k:
            self.final_index[owner, env] = -1  # cannot happen for episodes >= min_episode_length
            self.orphaned[owner, env] = True
        self.final_observations[k, env] = observation
        self.final_tokens[k, env] = tokens
        self.final_owner[k, env] = slot
        self.final_index[slot, env] = k

    def truncate_last(self) -> None:
        """End the newest transition's episode there, as a truncation (the env is about to be reset).

        The newest transition's next observation is kept only until the next :meth:`add` writes slot
        ``pos``; after a reset that slot holds a new episode's first frame, which would become the
        successor of a transition of the old episode. This moves the pending next observation into
        the final-frame store and marks the transition done by time limit (its target still
        bootstraps from that next observation). Call it before an env reset that cuts an episode
        (resuming a run, fine-tuning again on a re-seeded env); a no-op on an empty buffer.
        """
        if self.size() == 0:
            return
        slot = (self.pos - 1) % self.buffer_size
        for env in range(self.n_envs):
            if self.dones[slot, env] and self.final_index[slot, env] >= 0:
                continue  # the episode ended there already, its final frame is stored
            self._store_final(slot, env, self.pending_observations[env], self.pending_tokens[env])
            self.dones[slot, env] = 1.0
            self.timeouts[slot, env] = 1.0

    # ------------------------------------------------------------------ reading
    def size(self) -> int:
        return self.buffer_size if self.full else self.pos

    def sample(self, batch_size: int, env: Any = None) -> TaskReplaySamples:  # type: ignore[override]
        """``batch_size`` transitions, the same number of each task (the remainder at random)."""
        count = self.size()
        if count == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        per_task, rest = divmod(batch_size, self.n_envs)
        env_indices = np.concatenate(
            [np.repeat(np.arange(self.n_envs), per_task), np.random.choice(self.n_envs, rest, replace=False)]
        ).astype(np.int64)
        batch_inds = np.random.randint(0, count, size=len(env_indices))
        if self.full:  # slots are ordered from the oldest (pos) on
            batch_inds = (self.pos + batch_inds) % self.buffer_size
        # orphaned slots are replaced by the newest transition of the same task
        orphan = self.orphaned[batch_inds, env_indices]
        if orphan.any():
            batch_inds[orphan] = (self.pos - 1) % self.buffer_size
        return self._get_samples(batch_inds, env_indices)

    def _get_samples(self, batch_inds: np.ndarray, env_indices: np.ndarray) -> TaskReplaySamples:  # type: ignore[override]
        obs_values = self.observations[batch_inds, env_indices]
        obs_tokens = self.tokens[batch_inds, env_indices]
        next_slot = (batch_inds + 1) % self.buffer_size
        next_values = self.observations[next_slot, env_indices]
        next_tokens = self.tokens[next_slot, env_indices]
        newest = batch_inds == (self.pos - 1) % self.buffer_size
        next_values[newest] = self.pending_observations[env_indices[newest]]
        next_tokens[newest] = self.pending_tokens[env_indices[newest]]
        final = self.final_index[batch_inds, env_indices]
        ended = final >= 0
        next_values[ended] = self.final_observations[final[ended], env_indices[ended]]
        next_tokens[ended] = self.final_tokens[final[ended], env_indices[ended]]
        dones = self.dones[batch_inds, env_indices] * (1 - self.timeouts[batch_inds, env_indices])
        return TaskReplaySamples(
            observations={self.key: self.to_torch(obs_values), "tokens": self.to_torch(obs_tokens.astype(np.int64))},
            actions=self.to_torch(self.actions[batch_inds, env_indices]),
            next_observations={
                self.key: self.to_torch(next_values),
                "tokens": self.to_torch(next_tokens.astype(np.int64)),
            },
            dones=self.to_torch(dones).reshape(-1, 1),
            rewards=self.to_torch(self.rewards[batch_inds, env_indices]).reshape(-1, 1),
            task_indices=th.as_tensor(env_indices, device=self.device),
        )

    # ------------------------------------------------------------------ saving
    _ARRAYS = (
        "observations",
        "tokens",
        "actions",
        "rewards",
        "dones",
        "timeouts",
        "final_index",
        "orphaned",
        "final_observations",
        "final_tokens",
        "final_owner",
        "_final_next",
        "pending_observations",
        "pending_tokens",
    )

    def state(self) -> dict[str, Any]:
        """The buffer's contents as plain arrays (for a resumable checkpoint)."""
        out: dict[str, Any] = {name: getattr(self, name) for name in self._ARRAYS}
        out.update(pos=self.pos, full=self.full)
        return out

    def load_state(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`state` returned (shapes must match)."""
        for name in self._ARRAYS:
            current = getattr(self, name)
            value = np.asarray(state[name])
            if value.shape != current.shape:
                raise ValueError(f"replay state {name!r} has shape {value.shape}, this buffer {current.shape}")
            current[...] = value
        self.pos, self.full = int(state["pos"]), bool(state["full"])
