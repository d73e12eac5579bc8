"""The online loop of WM3C: act in a vector env, store episodes, update world model and behaviour.

:class:`OnlineLoop` is shared by training on a split's train tasks (``wm3c train``,
:mod:`agents.wm3c.online`) and adaptation to one test task (:mod:`agents.wm3c.adapt`). Env steps
count over sub-environments; ``train_ratio / (batch_size * batch_length)`` updates are owed per
env step once the ``prefill`` random steps are done, each a world-model update followed by a
behaviour update on the posterior states of that batch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
import torch

import compenv
from agents.wm3c.acting import PolicyState, action_spec, observation_spec
from agents.wm3c.behavior import Behavior
from agents.wm3c.config import WM3CConfig, resolve_encoder
from agents.wm3c.fit import mae_frames, mae_pretrain
from agents.wm3c.replay import EpisodeBuilder, EpisodeReplay
from agents.wm3c.world_model import WorldModel

AGENT = "wm3c"
#: config keys a resumed run may change (a longer budget, how often it logs, evaluates, checkpoints)
RESUMABLE_KEYS = tuple(
    f"run.{k}" for k in ("steps", "log_every", "checkpoint_every", "eval_every", "eval_episodes_per_task", "device")
)

__all__ = ["AGENT", "RESUMABLE_KEYS", "LoopState", "OnlineLoop", "agent_config", "build_agent_parts", "resolve_device"]


def resolve_device(name: str) -> str:
    """``auto``: CUDA when present, else CPU; otherwise the name, checked."""
    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"device {name!r} asked for, but torch sees no CUDA GPU; use --device cpu or auto")
    if name != "cpu" and not name.startswith("cuda"):
        raise ValueError(f"unknown device {name!r}; allowed: auto, cpu, cuda, cuda:N")
    return name


def build_agent_parts(cfg: WM3CConfig, obs_space: gym.Space, action_space: gym.Space, n_tasks: int, family: str):
    """The world model and behaviour for envs of these spaces (encoder ``auto``: from the observation's kind).

    The parts hold the resolved config (:func:`agents.wm3c.config.resolve_encoder`), ``model.cfg``."""
    cfg = agent_config(cfg, obs_space)
    obs_shape, _ = observation_spec(obs_space)
    action_dim, discrete = action_spec(action_space)
    nvec = compenv.get_family(family).nvec.tolist()
    model = WorldModel(cfg, obs_shape, action_dim, n_tasks, nvec).to(cfg.run.device)
    behavior = Behavior(cfg, model, discrete).to(cfg.run.device)
    return model, behavior


def agent_config(cfg: WM3CConfig, obs_space: gym.Space) -> WM3CConfig:
    """``cfg`` resolved for ``obs_space`` (encoder ``auto``), checked against it: an image encoder
    (``cnn``, ``mae``) for images of the config's ``image_size``, ``mlp`` for vectors."""
    obs_shape, kind = observation_spec(obs_space)
    cfg = resolve_encoder(cfg, obs_shape)
    allowed = ("cnn", "mae") if kind == "image" else ("mlp",)
    if cfg.model.encoder not in allowed:
        raise ValueError(
            f"the env gives {kind} observations of shape {obs_shape}, which need encoder {' or '.join(allowed)}; the "
            f"config has encoder {cfg.model.encoder!r} (use --set encoder=auto, a preset for this observation mode, "
            f"or --set encoder={allowed[0]})"
        )
    if kind == "image" and obs_shape[0] != cfg.model.image_size:
        raise ValueError(
            f"the env gives {obs_shape[0]}x{obs_shape[1]} images and the config image_size is {cfg.model.image_size}; "
            f"make the env with size={cfg.model.image_size} (--env size={cfg.model.image_size}) or set "
            f"image_size={obs_shape[0]}"
        )
    return cfg


@dataclass
class LoopState:
    """What a resumed loop needs besides modules, optimizers and replay."""

    env_steps: int = 0
    updates: int = 0
    updates_due: float = 0.0
    episodes: int = 0
    returns: list = field(default_factory=list)  # the last completed training episodes' returns


class OnlineLoop:
    """Acting, replay and updates for a vector env whose sub-env ``i`` runs table task ``task_ids[i]``."""

    def __init__(
        self,
        cfg: WM3CConfig,
        model: WorldModel,
        behavior: Behavior,
        replay: EpisodeReplay,
        vec: gym.vector.VectorEnv,
        *,
        task_ids: list[int],
        tokens: np.ndarray,
        seed: int,
        prefill: int,
        optimizers: dict[str, torch.optim.Optimizer] | None = None,
    ):
        self.cfg, self.model, self.behavior, self.replay, self.vec = cfg, model, behavior, replay, vec
        self.n = vec.num_envs
        self.task_ids = np.asarray(task_ids, dtype=np.int64)
        self.tokens = np.asarray(tokens, dtype=np.int64)
        self.prefill = int(prefill)
        self.optimizers = optimizers or {**model.make_optimizers(), **behavior.make_optimizers()}
        self.rng = np.random.default_rng([seed, 2])
        self.action_rng = np.random.default_rng([seed, 3])
        self.state = LoopState()
        self.policy = PolicyState(model, behavior, self.n)
        self.builder = EpisodeBuilder(self.n, model.action_dim, list(self.task_ids), self.tokens)
        self.discrete = behavior.actor.discrete
        self._obs: Any = None
        self._returns = np.zeros(self.n)
        self.per_update = cfg.run.train_ratio / (cfg.optim.batch_size * cfg.optim.batch_length)
        #: the update's arithmetic: "float32", or "bf16" (autocast; :meth:`autocast`)
        self.precision = "float32"
        #: the MAE-only updates before the first update (``optim.mae_pretrain_updates``; adaptation
        #: turns them off: its MAE is trained) and their progress bar
        self.pretrain_mae = True
        self.progress = False

    # ------------------------------------------------------------------ acting
    def start(self, seed: int) -> None:
        """Reset every sub-env (seeds ``seed + i``) and start their episodes."""
        obs, _ = self.vec.reset(seed=[int(seed) + i for i in range(self.n)])
        self._obs = obs
        self.policy.reset()
        self._returns[:] = 0
        for i in range(self.n):
            self.builder.first(i, _row(obs, i))

    def _random_actions(self) -> np.ndarray:
        if self.discrete:
            return self.action_rng.integers(self.model.action_dim, size=self.n)
        return self.action_rng.uniform(-1, 1, size=(self.n, self.model.action_dim)).astype(np.float32)

    def env_step(self) -> list[float]:
        """One step of every sub-env; stores finished episodes. Returns the finished episodes' returns."""
        if self.state.env_steps < self.prefill:
            actions = self._random_actions()
            self.policy.act(self._obs, self.task_ids, self.tokens)  # keeps the posterior in step
            self.policy.prev_action = self._encode(actions)
        else:
            actions = self.policy.act(self._obs, self.task_ids, self.tokens)
        obs, reward, terminated, truncated, info = self.vec.step(actions)
        stored = self._encode(actions).cpu().numpy()
        done_returns = []
        for i in range(self.n):
            self._returns[i] += float(reward[i])
            if terminated[i] or truncated[i]:
                final = info["final_obs"][i]
                self.builder.step(i, final, stored[i], float(reward[i]), bool(terminated[i]))
                self.replay.add(self.builder.finish(i))
                self.state.episodes += 1
                done_returns.append(float(self._returns[i]))
                self._returns[i] = 0
                self.builder.first(i, _row(obs, i))
                self.policy.reset(i)
            else:
                self.builder.step(i, _row(obs, i), stored[i], float(reward[i]), False)
        self._obs = obs
        self.state.env_steps += self.n
        self.state.returns = (self.state.returns + done_returns)[-2 * self.n :]
        return done_returns

    def _encode(self, actions: np.ndarray) -> torch.Tensor:
        a = torch.as_tensor(np.asarray(actions), device=self.model.step.device)
        return self.behavior.actor.encode(a if self.discrete else a.float())

    # ------------------------------------------------------------------ learning
    def autocast(self) -> torch.autocast:
        """The update's mixed precision: bf16 autocast with ``precision="bf16"`` (matmuls and
        convolutions in bfloat16, softmaxes, losses and the optimizers' state in float32), else off."""
        device = self.model.step.device.type
        return torch.autocast(device, dtype=torch.bfloat16, enabled=self.precision == "bf16")

    def update(self) -> dict[str, float]:
        """One world-model update, then one behaviour update on the same batch's posterior states."""
        cfg = self.cfg

        def sample(batch_size: int, length: int) -> dict[str, torch.Tensor]:
            return self.replay.sample(batch_size, length, self.rng, self.model.step.device)

        pre: dict[str, float] = {}
        if self.state.updates == 0 and self.pretrain_mae:  # MWM: the MAE alone, after the prefill (train.py:186-190)
            with self.autocast():
                pre = mae_pretrain(self.model, sample, self.optimizers, cfg, progress=self.progress)
        batch = sample(cfg.optim.batch_size, cfg.optim.batch_length)
        batch.update(mae_frames(self.model, sample, cfg))
        extras: dict[str, Any] = {}
        with self.autocast():
            metrics = self.model.update(batch, self.optimizers, extras_out=extras)
            metrics.update(pre)
            metrics.update(self.behavior.update(self.model, extras["post"], batch, self.optimizers))
        self.state.updates += 1
        return metrics

    def due_updates(self) -> int:
        """Updates owed after the last env step (none during the prefill or before an episode is stored)."""
        if self.state.env_steps < self.prefill or not len(self.replay):
            return 0
        self.state.updates_due += self.n * self.per_update
        due = int(math.floor(self.state.updates_due))
        self.state.updates_due -= due
        return due

    # ------------------------------------------------------------------ state
    def extra_state(self) -> dict[str, Any]:
        s = self.state
        return {
            "env_steps": s.env_steps,
            "updates": s.updates,
            "updates_due": s.updates_due,
            "episodes": s.episodes,
            "replay_added": self.replay.added,
            "returns": list(s.returns),
            "sampler": self.rng.bit_generator.state,
            "action_rng": self.action_rng.bit_generator.state,
        }

    def load_extra_state(self, extra: dict[str, Any]) -> None:
        self.state = LoopState(
            int(extra["env_steps"]),
            int(extra["updates"]),
            float(extra["updates_due"]),
            int(extra["episodes"]),
            list(extra["returns"]),
        )
        self.rng.bit_generator.state = extra["sampler"]
        self.action_rng.bit_generator.state = extra["action_rng"]


def _row(obs: Any, i: int) -> np.ndarray:
    return np.asarray(obs[i])
