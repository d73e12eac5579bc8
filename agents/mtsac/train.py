"""Training MT-SAC over a split's train tasks: run folder, logs, periodic evaluation, checkpoints, resume.

Everything around the SB3 model goes through ``agents.common`` (run folder, config checks, metric
logs, atomic checkpoints, curves); the SB3 model state is saved as module and optimizer state dicts
in that one checkpoint, and the replay buffer (when ``save_replay``) beside it, also atomically.
"""

from __future__ import annotations

import os
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from tqdm import tqdm

import compenv
from agents.common import (
    CheckpointError,
    MetricLogger,
    RunDir,
    config_from_dict,
    config_to_dict,
    load_checkpoint,
    plot_curves,
    restore_rng_state,
    save_checkpoint,
)
from agents.mtsac.config import MTSACConfig
from agents.mtsac.envs import SuiteVecEnv, make_train_env
from agents.mtsac.networks import MTSACPolicy, PixelTokenExtractor
from agents.mtsac.replay import FrameReplayBuffer
from agents.mtsac.sac import MultiTaskSAC
from compenv.io import atomic_path, atomic_write_text

AGENT = "mtsac"
RESUMABLE_KEYS = ("steps",)  # a resumed run may ask for a longer budget


def policy_kwargs(cfg: MTSACConfig) -> dict[str, Any]:
    """The SB3 policy keyword arguments of a config."""
    enc = cfg.encoder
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
    episode_length = 500 // cfg.action_repeat
    return MultiTaskSAC(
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


def resolve_tasks(cfg: MTSACConfig, phase: str) -> list[str]:
    """The config's train or test tasks, checked against the split."""
    split = compenv.load_split(cfg.split)
    if split.family != "metaworld":
        raise ValueError(f"MT-SAC acts on pixels: split {cfg.split!r} is of family {split.family!r}, not 'metaworld'")
    allowed = list(split.train if phase == "train" else split.test)
    chosen = cfg.train_tasks if phase == "train" else cfg.test_tasks
    if chosen is None:
        return allowed
    names = [compenv.get_task(t).name for t in chosen]
    bad = [n for n in names if n not in allowed]
    if bad:
        raise ValueError(f"{phase}_tasks {bad} are not {phase} tasks of split {cfg.split!r}; allowed: {allowed}")
    if not names:
        raise ValueError(f"{phase}_tasks is empty; give null (every {phase} task) or some of: {allowed}")
    return names


def env_settings(cfg: MTSACConfig) -> dict[str, Any]:
    """The environment settings every evaluation of this agent must use."""
    return {"size": cfg.size, "action_repeat": cfg.action_repeat}


# ---------------------------------------------------------------------------------- checkpoints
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
            "observation_space": model.observation_space,
            "action_space": model.action_space,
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


# ---------------------------------------------------------------------------------- training
class _RunCallback(BaseCallback):
    """Logs, evaluates and checkpoints during ``model.learn`` (every N environment steps)."""

    def __init__(self, cfg: MTSACConfig, run: RunDir, logger: MetricLogger, tasks: list[str], total: int):
        super().__init__()
        self.cfg, self.run, self.metrics, self.tasks = cfg, run, logger, tasks
        self.bar = tqdm(total=total, desc="mtsac train", unit="step", dynamic_ncols=True)
        self.last = {"log": 0, "eval": 0, "ckpt": 0}
        self.t0, self.n0 = time.perf_counter(), 0
        self.updates0 = 0

    def _on_training_start(self) -> None:
        step = self.model.num_timesteps
        self.last = dict.fromkeys(self.last, step)
        self.n0, self.updates0, self.t0 = step, self.model._n_updates, time.perf_counter()
        self.bar.update(step - self.bar.n)

    def _due(self, name: str, every: int) -> bool:
        if every > 0 and self.model.num_timesteps - self.last[name] >= every:
            self.last[name] = self.model.num_timesteps
            return True
        return False

    def _on_step(self) -> bool:
        model: MultiTaskSAC = self.model  # type: ignore[assignment]
        step = model.num_timesteps
        self.bar.update(step - self.bar.n)
        if self._due("log", self.cfg.log_every):
            self.log_row()
        if self._due("eval", self.cfg.eval_every):
            report = evaluate_policy_model(model, self.cfg, self.tasks, "train", self.cfg.eval_episodes)
            row = {"eval/train_success": _mean_success(report)}
            row["eval/train_return"] = float(np.mean([r.episode_return for r in report.episodes]))
            for task, stats in report.per_task().items():
                row[f"eval_success/{task}"] = float(stats["success"])
            self.metrics.log(step, row)
        if self._due("ckpt", self.cfg.checkpoint_every):
            save(model, self.cfg, self.run, self.tasks)
        return True

    def log_row(self) -> None:
        model: MultiTaskSAC = self.model  # type: ignore[assignment]
        env: SuiteVecEnv = model.get_env()  # type: ignore[assignment]
        elapsed = max(time.perf_counter() - self.t0, 1e-9)
        row: dict[str, float] = dict(model.last_losses)
        row["speed/env_steps_per_s"] = (model.num_timesteps - self.n0) / elapsed
        row["speed/grad_steps_per_s"] = (model._n_updates - self.updates0) / elapsed
        for i, temp in enumerate(model.temperatures()):
            name = self.tasks[i] if model.n_temperatures > 1 else "shared"
            row[f"temperature/{name}"] = float(temp)
        if env.finished:
            row["rollout/return"] = float(np.mean([r for _, r, _ in env.finished]))
            row["rollout/success"] = float(np.mean([s for _, _, s in env.finished]))
            env.finished.clear()
        self.metrics.log(model.num_timesteps, row)

    def _on_training_end(self) -> None:
        self.bar.close()


def _mean_success(report: compenv.Report) -> float:
    return float(np.mean([r.success for r in report.episodes]))


def evaluate_policy_model(
    model: MultiTaskSAC, cfg: MTSACConfig, tasks: list[str], phase: str, episodes: int, progress: bool = False
) -> compenv.Report:
    """``compenv.evaluate`` of the model's current policy on ``tasks`` of ``phase``."""
    from agents.mtsac.protocol import MTSACAgent

    agent = MTSACAgent(model.policy, cfg, source=f"training step {model.num_timesteps}")
    return compenv.evaluate(
        agent,
        cfg.split,
        phase=phase,
        episodes=episodes,
        seed=cfg.seed,
        tasks=tasks,
        progress=progress,
        **env_settings(cfg),
    )


def train(cfg: MTSACConfig, out: str | os.PathLike, resume: bool = False) -> RunDir:
    """Train MT-SAC on the config's train tasks into run folder ``out`` (``resume`` continues it).

    Ends with a checkpoint, the final evaluation reports on the train and test tasks
    (``eval/train.json|md``, ``eval/test.json|md``) and learning curves (``plots/``).
    """
    if cfg.torch_threads > 0:
        th.set_num_threads(cfg.torch_threads)
    tasks = resolve_tasks(cfg, "train")
    test_tasks = resolve_tasks(cfg, "test")
    cfg_dict = config_to_dict(cfg)
    run = RunDir.create(out, agent=AGENT, config=cfg_dict, resume=resume, ignore_keys=RESUMABLE_KEYS)
    payload = None
    if resume:
        payload = load_checkpoint(run.checkpoint_path, agent=AGENT, config=cfg_dict, ignore_keys=RESUMABLE_KEYS)
        if payload["step"] >= cfg.steps:
            raise ValueError(f"{str(run.path)!r} is already at step {payload['step']} >= --steps {cfg.steps}")
    env = make_train_env(tasks, cfg.size, cfg.action_repeat, cfg.vectorization_mode)
    model = build_model(cfg, env, n_temperatures=len(tasks) if cfg.per_task_temperature else 1)
    if payload is not None:
        restore(model, payload, run)
    metrics = MetricLogger(run, resume_step=payload["step"] if payload else None)
    callback = _RunCallback(cfg, run, metrics, tasks, cfg.steps)
    try:
        model.learn(
            total_timesteps=cfg.steps - model.num_timesteps,
            callback=callback,
            reset_num_timesteps=payload is None,
            log_interval=None,
        )
        callback.log_row()
        save(model, cfg, run, tasks)
        final = {}
        for phase, names in (("train", tasks), ("test", test_tasks)):
            report = evaluate_policy_model(model, cfg, names, phase, cfg.final_eval_episodes, progress=True)
            report.to_json(run.path / "eval" / f"{phase}.json")
            atomic_write_text(run.path / "eval" / f"{phase}.md", report.table() + "\n")
            final[f"final/{phase}_success"] = _mean_success(report)
        metrics.log(model.num_timesteps, final)
    finally:
        metrics.close()
        env.close()
    write_curves(run)
    return run


def write_curves(run: RunDir) -> list[Path]:
    """Learning curves of a run (losses, rollout return/success, evaluations) under ``plots/``."""
    rows = run.metrics()
    written = []
    groups = {
        "losses": ["train/critic", "train/actor", "train/alpha_loss", "train/q", "train/entropy"],
        "rollout": ["rollout/return", "rollout/success", "eval/train_success", "eval/train_return"],
        "speed": ["speed/env_steps_per_s", "speed/grad_steps_per_s"],
    }
    for name, keys in groups.items():
        present = [k for k in keys if any(r.get(k) is not None for r in rows)]
        if present:
            written.append(plot_curves(rows, run.plots_dir / f"{name}.png", keys=present, title=f"MT-SAC {name}"))
    return written
