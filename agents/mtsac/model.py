"""The SB3 model of an MT-SAC config: its policy arguments, building it, and its checkpoint.

Training (:mod:`agents.mtsac.train`) and the agent (:mod:`agents.mtsac.agent`) both build and
restore models through this module; the SB3 model state is saved as module and optimizer state
dicts in one ``agents.common`` checkpoint, and the replay buffer (when ``save_replay``) beside it,
also atomically.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.logger import Logger

from agents.common import (
    CheckpointError,
    RunDir,
    config_from_dict,
    config_to_dict,
    load_checkpoint,
    restore_rng_state,
    save_checkpoint,
)
from agents.mtsac.config import MTSACConfig
from agents.mtsac.envs import SuiteVecEnv
from agents.mtsac.networks import MTSACPolicy, PixelTokenExtractor, StateTokenExtractor
from agents.mtsac.replay import FrameReplayBuffer
from agents.mtsac.sac import MultiTaskSAC
from agents.mtsac.spaces import space_to_data
from compenv.io import atomic_path

AGENT = "mtsac"
RESUMABLE_KEYS = ("steps",)  # a resumed run may ask for a longer budget


def policy_kwargs(cfg: MTSACConfig) -> dict[str, Any]:
    """The SB3 policy keyword arguments of a config (the extractor of its ``obs_mode``)."""
    enc = cfg.encoder
    if cfg.obs_mode == "state":
        return {
            "net_arch": list(cfg.hidden),
            "features_extractor_class": StateTokenExtractor,
            "features_extractor_kwargs": {"state_layers": list(enc.state_layers), "token_dim": enc.token_dim},
        }
    return {
        "net_arch": list(cfg.hidden),
        "features_extractor_class": PixelTokenExtractor,
        "features_extractor_kwargs": {
            "channels": enc.channels,
            "layers": enc.layers,
            "features_dim": enc.features_dim,
            "token_dim": enc.token_dim,
        },
        "normalize_images": True,
    }


def build_model(
    cfg: MTSACConfig,
    env: SuiteVecEnv,
    n_temperatures: int,
    buffer_size: int | None = None,
    learning_starts: int | None = None,
    seeded: bool = True,
) -> MultiTaskSAC:
    """A ``MultiTaskSAC`` on ``env`` for ``cfg`` (``buffer_size`` and ``learning_starts`` in env steps).

    ``seeded``: SB3 seeds the global RNGs, the action space and ``env`` with ``cfg.seed`` (training);
    false: it seeds nothing and ``env`` keeps the seed it was reset with (the caller seeds the rest).
    """
    episode_length = max(env.get_attr("max_episode_steps"))  # the suite's episode length, in agent steps
    model = MultiTaskSAC(
        MTSACPolicy,
        env,
        n_temperatures=n_temperatures,
        aug_pad=cfg.aug_pad,
        alpha_lr=cfg.alpha_lr,
        learning_rate=cfg.lr,
        buffer_size=buffer_size or cfg.buffer_size,
        # SB3 counts learning_starts in env steps summed over sub-envs, as we do
        learning_starts=cfg.learning_starts if learning_starts is None else learning_starts,
        batch_size=cfg.batch_size,
        tau=cfg.tau,
        gamma=cfg.gamma,
        train_freq=(cfg.train_freq, "step"),
        gradient_steps=cfg.gradient_steps,
        ent_coef=f"auto_{cfg.init_temperature}",
        replay_buffer_class=FrameReplayBuffer,
        replay_buffer_kwargs={"min_episode_length": max(2, episode_length)},
        policy_kwargs=policy_kwargs(cfg),
        seed=cfg.seed if seeded else None,
        device="auto",
        verbose=0,
    )
    # a logger of the model's own, writing nowhere: without one, every learn() makes an empty
    # SB3-<time> folder in the system's temp dir (its metrics go to the run's MetricLogger instead)
    model.set_logger(Logger(folder=None, output_formats=[]))
    return model


def replay_path(run: RunDir) -> Path:
    return run.path / "replay.npz"


def save(model: MultiTaskSAC, cfg: MTSACConfig, run: RunDir, tasks: list[str]) -> None:
    """Checkpoint the model (and, with ``save_replay``, its replay buffer) into the run folder."""
    if cfg.save_replay:
        with atomic_path(replay_path(run)) as tmp, open(tmp, "wb") as handle:
            np.savez(handle, checkpoint_step=model.num_timesteps, **model.replay_buffer.state())
    save_checkpoint(
        run.checkpoint_path,
        agent=AGENT,
        config=config_to_dict(cfg),
        step=model.num_timesteps,
        modules={"policy": model.policy},
        optimizers={
            "actor": model.actor.optimizer,
            "critic": model.critic.optimizer,
            "temperature": model.ent_coef_optimizer,
        },
        extra={
            "log_ent_coef": model.log_ent_coef.detach().cpu(),
            "n_updates": model._n_updates,
            "train_tasks": tasks,
            "observation_space": space_to_data(model.observation_space),
            "action_space": space_to_data(model.action_space),
            "replay_step": model.num_timesteps if cfg.save_replay else None,
        },
    )


def restore(model: MultiTaskSAC, payload: dict[str, Any], run: RunDir) -> None:
    """Load a checkpoint's state (and the replay saved with it, if any) into ``model``."""
    model.policy.load_state_dict(payload["modules"]["policy"])
    model.actor.optimizer.load_state_dict(payload["optimizers"]["actor"])
    model.critic.optimizer.load_state_dict(payload["optimizers"]["critic"])
    with th.no_grad():
        model.log_ent_coef.copy_(payload["extra"]["log_ent_coef"])
    model.ent_coef_optimizer.load_state_dict(payload["optimizers"]["temperature"])
    model.num_timesteps = int(payload["step"])
    model._n_updates = int(payload["extra"]["n_updates"])
    restored = False
    if payload["extra"].get("replay_step") == payload["step"] and replay_path(run).exists():
        with np.load(replay_path(run)) as data:
            # the replay is written just before the checkpoint: a crash between the two leaves a newer one
            if int(data["checkpoint_step"]) == payload["step"]:
                model.replay_buffer.load_state({k: data[k] for k in data.files})
                # learn resets the env: the saved newest transition's episode ends there
                model.replay_buffer.truncate_last()
                restored = True
            else:
                warnings.warn(
                    f"{replay_path(run)} is of step {int(data['checkpoint_step'])}, the checkpoint of step "
                    f"{payload['step']}: resuming with an empty replay",
                    stacklevel=2,
                )
    if not restored:  # an empty replay (save_replay: false, or a stale one): refill it before updating
        model.replay_warmup = model.learning_starts
    restore_rng_state(payload["rng"])


def read_checkpoint(source: str | os.PathLike) -> tuple[dict[str, Any], MTSACConfig, RunDir | None]:
    """A checkpoint of MT-SAC from a run folder or a checkpoint file (clear errors otherwise)."""
    path = Path(source)
    run = None
    if path.is_dir():
        run = RunDir.open(path, agent=AGENT)
        path = run.checkpoint_path
        if not path.exists():
            raise CheckpointError(f"run {str(run.path)!r} has no checkpoint yet ({path.name} is missing)")
    payload = load_checkpoint(path, agent=AGENT)
    return payload, config_from_dict(MTSACConfig, payload["config"]), run
