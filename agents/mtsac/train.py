"""Training MT-SAC over a split's train tasks: run folder, logs, periodic evaluation, checkpoints, resume.

Everything around the SB3 model goes through ``agents.common`` (run folder, config checks, metric
logs, atomic checkpoints, curves); the model itself is built, saved and restored by
:mod:`agents.mtsac.model`.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from tqdm import tqdm

import compenv
from agents.common import (
    MetricLogger,
    RunDir,
    config_to_dict,
    load_checkpoint,
    plot_curves,
)
from agents.mtsac.agent import MTSACAgent
from agents.mtsac.config import MTSACConfig
from agents.mtsac.envs import SuiteVecEnv, make_train_env
from agents.mtsac.model import AGENT, RESUMABLE_KEYS, build_model, restore, save
from agents.mtsac.sac import MultiTaskSAC
from compenv.io import atomic_write_text


def resolve_tasks(cfg: MTSACConfig, phase: str) -> list[str]:
    """The config's train or test tasks, checked against the split."""
    split = compenv.load_split(cfg.split)
    if split.family != "metaworld":
        raise ValueError(
            f"MT-SAC acts on Meta-World pixels or states: split {cfg.split!r} is of family {split.family!r}, "
            "not 'metaworld'"
        )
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
    """The environment settings every evaluation of this agent must use (``size`` only for pixels)."""
    if cfg.obs_mode == "state":
        return {"obs_mode": "state", "action_repeat": cfg.action_repeat}
    return {"size": cfg.size, "action_repeat": cfg.action_repeat}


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
        self.logged_step: int | None = None  # the step of the last row log_row wrote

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
            report.to_json(self.run.path / "evals" / f"step{step:09d}-train.json")
            row = {"eval/train_success": _mean_success(report)}
            row["eval/train_return"] = float(np.mean([r.episode_return for r in report.episodes]))
            for task, stats in report.per_task().items():
                row[f"eval_success/{task}"] = float(stats["success"])
            self.metrics.log(step, row)
        if self._due("ckpt", self.cfg.checkpoint_every):
            save(model, self.cfg, self.run, self.tasks)
        return True

    def log_row(self) -> None:
        """Log the losses, speed, temperatures and finished episodes at this step (once per step)."""
        model: MultiTaskSAC = self.model  # type: ignore[assignment]
        if model.num_timesteps == self.logged_step:  # the run's last step, logged by _on_step already
            return
        self.logged_step = model.num_timesteps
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
    agent = MTSACAgent(model.policy, cfg, source=f"training step {model.num_timesteps}")
    return compenv.evaluate(
        agent,
        cfg.split,
        phase=phase,
        episodes=episodes,
        seed=cfg.eval_seed,
        run=f"seed{cfg.seed}",
        tasks=tasks,
        progress=progress,
        **env_settings(cfg),
    )


def train(cfg: MTSACConfig, out: str | os.PathLike, resume: bool = False, force: bool = False) -> RunDir:
    """Train MT-SAC on the config's train tasks into run folder ``out`` (``resume`` continues it).

    Each periodic evaluation's report goes to ``evals/stepNNNNNNNNN-train.json``; the run ends with a
    checkpoint, the final evaluation reports on the train and test tasks (``eval/train.json|md``,
    ``eval/test.json|md``) and learning curves (``plots/``). Resuming a run that reached ``steps``
    but was stopped before its final evaluation was written runs that evaluation only.
    """
    if cfg.torch_threads > 0:
        th.set_num_threads(cfg.torch_threads)
    tasks = resolve_tasks(cfg, "train")
    test_tasks = resolve_tasks(cfg, "test")
    cfg_dict = config_to_dict(cfg)
    run = RunDir.create(out, agent=AGENT, config=cfg_dict, resume=resume, ignore_keys=RESUMABLE_KEYS, force=force)
    payload = None
    trained = False  # a run killed after its last checkpoint, before its final evaluation was written
    if resume:
        payload = load_checkpoint(run.checkpoint_path, agent=AGENT, config=cfg_dict, ignore_keys=RESUMABLE_KEYS)
        if payload["step"] >= cfg.steps:
            if all((run.path / "eval" / f"{phase}.json").exists() for phase in ("train", "test")):
                raise ValueError(
                    f"{str(run.path)!r} is already at step {payload['step']} >= --steps {cfg.steps} and has its final "
                    "evaluation (eval/train.json, eval/test.json); give a larger --steps to train it further"
                )
            trained = True  # only the final evaluation is left to do
    env = make_train_env(tasks, cfg.size, cfg.action_repeat, cfg.vectorization_mode, cfg.obs_mode)
    model = build_model(cfg, env, n_temperatures=len(tasks) if cfg.per_task_temperature else 1)
    if payload is not None:
        restore(model, payload, run)
    metrics = MetricLogger(run, resume_step=payload["step"] if payload else None)
    callback = _RunCallback(cfg, run, metrics, tasks, cfg.steps)
    try:
        if not trained:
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
