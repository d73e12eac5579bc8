"""Acting with a WM3C model: one recurrent posterior per environment, a batch in one forward pass.

:class:`PolicyState` holds the posterior ``s_t`` and the last action of ``n`` environments; each
:meth:`PolicyState.act` call takes the ``n`` observations at once, advances every posterior
(transition from ``s_{t-1}, a_{t-1}``, then representation from ``o_t``) and samples the ``n``
actions from the actor on the reward-masked features (or, given a :class:`~agents.wm3c.planning.Planner`'s
settings, plans them with the world model). An environment whose episode starts is
marked with :meth:`PolicyState.reset`: its state starts afresh (:meth:`WorldModel.reset_state`) and
its last action is zeroed, as in training.

Sampling (the posterior's latents, and actions unless deterministic) draws from torch's global
random stream, or, given a ``seed``, from a stream of the policy's own (:class:`PrivateRNG`), so
that an evaluation gives the same episodes whatever else has drawn random numbers before it.
"""

from __future__ import annotations

import contextlib
import zlib
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from agents.wm3c.behavior import Behavior
from agents.wm3c.planning import Planner, PlanSettings
from agents.wm3c.world_model import State, WorldModel

__all__ = ["PolicyState", "PrivateRNG", "action_spec", "observation_spec", "stream_seed"]


def stream_seed(*parts: int | str) -> int:
    """A 63-bit seed from integers and strings (strings by their CRC-32), the same in every process."""
    ints = [zlib.crc32(p.encode()) if isinstance(p, str) else int(p) for p in parts]
    return int(np.random.SeedSequence(ints).generate_state(2, dtype=np.uint64)[0] >> np.uint64(1))


class PrivateRNG:
    """A random stream of its own for code that samples from torch's global generator
    (``Distribution.sample`` takes no generator): inside ``with rng:`` the global state is this
    stream's, and the caller's global state is restored on exit, untouched."""

    def __init__(self, seed: int, device: torch.device):
        self.devices = [device] if device.type == "cuda" else []
        with torch.random.fork_rng(devices=self.devices):
            torch.manual_seed(int(seed))
            self._save()

    def _save(self) -> None:
        self.cpu = torch.get_rng_state()
        self.cuda = torch.cuda.get_rng_state(self.devices[0]) if self.devices else None

    def __enter__(self) -> PrivateRNG:
        self._fork = torch.random.fork_rng(devices=self.devices)
        self._fork.__enter__()
        torch.set_rng_state(self.cpu)
        if self.devices:
            torch.cuda.set_rng_state(self.cuda, self.devices[0])
        return self

    def __exit__(self, *exc) -> None:
        self._save()
        self._fork.__exit__(*exc)


def observation_spec(space: gym.Space) -> tuple[tuple[int, ...], str]:
    """The shape and kind (``"image"`` or ``"vector"``) of observations the model reads from ``space``."""
    if isinstance(space, gym.spaces.Box) and space.dtype == np.uint8 and len(space.shape) == 3:
        return tuple(space.shape), "image"
    if isinstance(space, gym.spaces.Box) and len(space.shape) == 1:
        return tuple(space.shape), "vector"
    raise ValueError(
        f"WM3C reads uint8 images (H, W, C) or float vectors; got the observation space {space} "
        "(for CompMW use obs_mode='pixels' or 'state', without include_tokens)"
    )


def action_spec(space: gym.Space) -> tuple[int, bool]:
    """``(action_dim, discrete)`` of an action space: ``Discrete(n)`` (one-hot) or a bounded ``Box``."""
    if isinstance(space, gym.spaces.Discrete):
        return int(space.n), True
    if isinstance(space, gym.spaces.Box) and len(space.shape) == 1:
        if not (np.all(space.low == -1) and np.all(space.high == 1)):
            raise ValueError(f"WM3C's continuous actor acts in [-1, 1]; the action space is {space}")
        return int(space.shape[0]), False
    raise ValueError(f"WM3C acts in Discrete or 1-d Box action spaces, got {space}")


class PolicyState:
    """The posterior and last action of ``n`` environments, advanced together."""

    def __init__(
        self, model: WorldModel, behavior: Behavior, n: int, seed: int | None = None, plan: PlanSettings | None = None
    ):
        self.model, self.behavior, self.n = model, behavior, int(n)
        #: with ``plan``, the world model's search chooses the actions (:mod:`agents.wm3c.planning`)
        self.planner = Planner(plan, model, behavior, self.n) if plan is not None else None
        dev = model.step.device
        self.rng = PrivateRNG(seed, dev) if seed is not None else None
        self.state: State = model.initial(self.n)
        self.prev_action = torch.zeros(self.n, model.action_dim, device=dev)
        self.first = torch.ones(self.n, device=dev)

    def reset(self, index: int | np.ndarray | None = None) -> None:
        """Mark environments (all when ``index`` is None) as starting an episode."""
        if index is None:
            self.first[:] = 1.0
        else:
            self.first[torch.as_tensor(np.atleast_1d(index), dtype=torch.long)] = 1.0

    @torch.no_grad()
    def act(self, obs: Any, task: np.ndarray, tokens: np.ndarray, deterministic: bool = False) -> np.ndarray:
        """Actions for the ``n`` observations ``obs`` of tasks ``task (n,)`` (table ids, -1 for none)
        with token ids ``tokens (n, m)``: class ids ``(n,)`` or vectors ``(n, A)``."""
        model = self.model
        was_training = model.training
        model.eval()
        try:
            with self.rng if self.rng is not None else contextlib.nullcontext():
                return self._act(obs, task, tokens, deterministic)
        finally:
            model.train(was_training)

    def _act(self, obs: Any, task: np.ndarray, tokens: np.ndarray, deterministic: bool) -> np.ndarray:
        model, dev = self.model, self.model.step.device
        obs_t = torch.as_tensor(np.asarray(obs), device=dev)
        if obs_t.dtype != torch.uint8:
            obs_t = obs_t.float()
        task_t = torch.as_tensor(np.asarray(task, dtype=np.int64), device=dev)
        tokens_t = torch.as_tensor(np.asarray(tokens, dtype=np.int64), device=dev)
        ctx = model.context(tokens_t, self.n)
        embed_proj = model.post_embed(model.embed(obs_t))
        post, _ = model.observe_step(self.state, self.prev_action, self.first, embed_proj, ctx)
        sample = self._choose(post, task_t, tokens_t, deterministic)
        self.prev_action = self.behavior.actor.encode(sample)
        self.state = post
        self.first[:] = 0.0
        return sample.cpu().numpy()

    def _choose(self, post: State, task: torch.Tensor, tokens: torch.Tensor, deterministic: bool) -> torch.Tensor:
        """The actions from the posteriors: the planner's where it plans (every env, or with
        ``plan_tasks=unseen`` the envs of tasks without a row, ``task == -1``), the actor's elsewhere."""
        planner = self.planner

        def actor() -> torch.Tensor:
            return self.behavior.actor.act(Behavior.policy_features(self.model, post, task, tokens), deterministic)

        if planner is None:
            return actor()
        rows = task < 0 if planner.settings.tasks == "unseen" else torch.ones_like(task, dtype=torch.bool)
        if not bool(rows.any()):
            return actor()
        planned = planner.act(post, task, tokens, self.first)
        if bool(rows.all()):
            return planned
        acted = actor()
        return torch.where(rows.reshape(-1, *([1] * (acted.dim() - 1))), planned.to(acted.dtype), acted)
