"""Offline fit of the world model on fixed sequences: batches, the update loop, checkpoints.

Shared by ``wm3c identify`` (CompSynth) and ``wm3c pretrain`` (Meta-World pixels). Sequences are
held as tensors ``(E, T, ...)`` in the model's convention (``prev_action`` is ``a_{t-1}``, zero at
the first step; ``reward`` is received on arriving at ``o_t``). A batch is ``batch_size`` windows
of ``batch_length`` steps at random episodes and offsets; the state is reset at each window start.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from agents.common import (
    CheckpointError,
    MetricLogger,
    RunDir,
    config_to_dict,
    load_checkpoint,
    restore_rng_state,
    save_checkpoint,
)
from agents.wm3c.config import WM3CConfig, config_mismatch
from agents.wm3c.world_model import WorldModel

AGENT = "wm3c"
#: keys a resumed run may change (a longer budget, how often it logs)
RESUMABLE_KEYS = ("run.steps", "run.log_every", "run.checkpoint_every", "run.eval_every", "offline.snapshot_every")

__all__ = [
    "AGENT",
    "RESUMABLE_KEYS",
    "Sequences",
    "create_run",
    "fit",
    "load_model",
    "load_wm3c_checkpoint",
    "mae_frames",
    "mae_pretrain",
    "sample_batch",
    "snapshot_path",
    "snapshots",
]


def create_run(
    out: str | Path, cfg: WM3CConfig, resume: bool, ignore_keys: tuple[str, ...], force: bool = False
) -> RunDir:
    """:meth:`RunDir.create` for ``cfg``."""
    return RunDir.create(
        out, agent=AGENT, config=config_to_dict(cfg), resume=resume, ignore_keys=ignore_keys, force=force
    )


def load_wm3c_checkpoint(
    path: str | Path, cfg: WM3CConfig, ignore_keys: tuple[str, ...], map_location: Any = "cpu"
) -> dict[str, Any]:
    """A WM3C checkpoint written with ``cfg`` (except the dotted ``ignore_keys``)."""
    payload = load_checkpoint(path, agent=AGENT, map_location=map_location)
    mismatched = config_mismatch(config_to_dict(cfg), payload["config"], ignore_keys)
    if mismatched:
        raise CheckpointError(
            f"{str(path)!r} was written with another config; mismatched keys: {', '.join(mismatched)}"
        )
    return payload


@dataclass
class Sequences:
    """Episodes for offline training: every field ``(E, T, ...)`` except ``task``/``tokens`` ``(E, ...)``."""

    obs: torch.Tensor
    prev_action: torch.Tensor
    reward: torch.Tensor
    cont: torch.Tensor
    task: torch.Tensor
    tokens: torch.Tensor

    def __len__(self) -> int:
        return self.obs.shape[0]

    @property
    def length(self) -> int:
        return self.obs.shape[1]


def sample_batch(data: Sequences, batch_size: int, length: int, rng: np.random.Generator, device="cpu"):
    """``batch_size`` random windows of ``length`` steps (``is_first`` set at each window start)."""
    if length > data.length:
        raise ValueError(f"batch_length {length} exceeds the episode length {data.length}")
    episodes = torch.as_tensor(rng.integers(len(data), size=batch_size))
    starts = torch.as_tensor(rng.integers(data.length - length + 1, size=batch_size))
    index = starts[:, None] + torch.arange(length)[None]
    rows = episodes[:, None].expand(-1, length)
    is_first = torch.zeros(batch_size, length)
    is_first[:, 0] = 1.0
    batch = {
        "obs": data.obs[rows, index],
        "prev_action": data.prev_action[rows, index],
        "reward": data.reward[rows, index],
        "cont": data.cont[rows, index],
        "is_first": is_first,
        "task": data.task[episodes],
        "tokens": data.tokens[episodes],
    }
    return {k: v.to(device) for k, v in batch.items()}


def fit(
    model: WorldModel,
    data: Sequences,
    cfg: WM3CConfig,
    run: RunDir,
    *,
    resume: bool = False,
    progress: bool = True,
    on_eval=None,
) -> dict[str, Any]:
    """Train ``model`` for ``cfg.run.steps`` updates (continuing from ``run``'s checkpoint with ``resume``).

    Logs every ``log_every`` updates, checkpoints every ``checkpoint_every`` and at the end, keeps the
    weights every ``offline.snapshot_every`` updates (0: never; :func:`snapshots`), and calls
    ``on_eval(step)`` every ``eval_every`` updates (0: never) when given. Returns the last metrics.
    """
    optimizers = model.make_optimizers()
    rng = np.random.default_rng([cfg.run.seed, 1])
    config = config_to_dict(cfg)
    resume_step = None
    if resume and run.checkpoint_path.exists():
        payload = load_wm3c_checkpoint(run.checkpoint_path, cfg, RESUMABLE_KEYS)
        model.load_state_dict(payload["modules"]["world_model"])
        for name, opt in optimizers.items():
            opt.load_state_dict(payload["optimizers"][name])
        restore_rng_state(payload["rng"])
        rng.bit_generator.state = payload["extra"]["sampler"]
        resume_step = int(payload["step"])
    logger = MetricLogger(run, resume_step=resume_step)

    def checkpoint() -> None:
        save_checkpoint(
            run.checkpoint_path,
            agent=AGENT,
            config=config,
            step=int(model.step),
            modules={"world_model": model},
            optimizers=optimizers,
            extra={"sampler": rng.bit_generator.state},
        )

    metrics: dict[str, float] = {}
    start = int(model.step)

    def snapshot(step: int) -> None:  # the weights alone, for scoring the model as it was at this step
        save_checkpoint(
            snapshot_path(run.path, step), agent=AGENT, config=config, step=step, modules={"world_model": model}
        )

    if cfg.offline.snapshot_every and start == 0:  # the curve starts at the untrained model
        snapshot(0)

    def sample(batch_size: int, length: int) -> dict[str, torch.Tensor]:
        return sample_batch(data, batch_size, length, rng, cfg.run.device)

    if start == 0:  # a resumed run (step > 0) did its MAE-only updates before its first checkpoint
        pre = mae_pretrain(model, sample, optimizers, cfg, progress)
        if pre:
            logger.log(0, pre)
    bar = tqdm(total=cfg.run.steps, initial=start, desc="wm3c train", disable=not progress, dynamic_ncols=True)
    t0 = time.perf_counter()  # updates per second since this process began, as the online loop logs it
    try:
        while int(model.step) < cfg.run.steps:
            batch = sample(cfg.optim.batch_size, cfg.optim.batch_length)
            batch.update(mae_frames(model, sample, cfg))
            metrics = model.update(batch, optimizers)
            step = int(model.step)
            bar.update(1)
            if step % cfg.run.log_every == 0 or step == cfg.run.steps:
                metrics["speed/updates_per_s"] = (step - start) / max(time.perf_counter() - t0, 1e-9)
                logger.log(step, metrics)
                bar.set_postfix(
                    rep=f"{metrics['loss/rep']:.3f}",
                    kl=f"{metrics['loss/kl_dyn']:.2f}",
                    ups=f"{metrics['speed/updates_per_s']:.2f}",
                )
            if on_eval is not None and cfg.run.eval_every and step % cfg.run.eval_every == 0:
                logger.log(step, on_eval(step))
            if step % cfg.run.checkpoint_every == 0 or step == cfg.run.steps:
                checkpoint()
            if cfg.offline.snapshot_every and step % cfg.offline.snapshot_every == 0:
                snapshot(step)
        if int(model.step) == start:  # nothing to do (already trained): still leave a checkpoint
            checkpoint()
    finally:
        bar.close()
        logger.close()
    return metrics


def mae_frames(
    model: WorldModel, sample: Callable[[int, int], dict[str, torch.Tensor]], cfg: WM3CConfig
) -> dict[str, torch.Tensor]:
    """The MAE's own batch (``optim.mae_batch`` > 0 and a trainable MAE; else nothing, and the MAE
    trains on the world model's batch): ``mae_batch`` frames and their rewards, drawn by
    ``sample(batch_size, length)`` as ``mae_batch / mae_batch_length`` windows of
    ``optim.mae_batch_length`` steps (1: single frames), apart from the world model's windows
    (MWM draws its MAE batches from the replay by themselves, train.py:175)."""
    if not cfg.optim.mae_batch or not model.mae_parameters():
        return {}
    length = cfg.optim.mae_batch_length
    frames = sample(cfg.optim.mae_batch // length, length)
    return {"mae_obs": frames["obs"].flatten(0, 1), "mae_reward": frames["reward"].flatten(0, 1)}


def mae_pretrain(
    model: WorldModel,
    sample: Callable[[int, int], dict[str, torch.Tensor]],
    optimizers: dict[str, torch.optim.Optimizer],
    cfg: WM3CConfig,
    progress: bool = True,
) -> dict[str, float]:
    """``optim.mae_pretrain_updates`` updates of the MAE alone, before the world model's first
    (MWM train.py:189-190): its own batches (:func:`mae_frames`) or, ``mae_batch`` 0, the frames of a
    world-model batch drawn by ``sample``. Returns the last update's metrics under ``mae_pretrain/``
    with the updates done and their wall time (empty when there are none to do)."""
    n = cfg.optim.mae_pretrain_updates
    if not n or not model.mae_parameters():
        return {}
    metrics: dict[str, float] = {}
    t0 = time.perf_counter()
    with tqdm(total=n, desc="mae pretrain", disable=not progress, dynamic_ncols=True) as bar:
        for i in range(n):
            batch = mae_frames(model, sample, cfg) or sample(cfg.optim.batch_size, cfg.optim.batch_length)
            metrics = model.mae_update(batch, optimizers, mae_step=i)
            bar.update(1)
            if (i + 1) % max(1, cfg.run.log_every) == 0 or i + 1 == n:
                bar.set_postfix(recon=f"{metrics['mae/recon']:.4f}")
    out = {f"mae_pretrain/{k.split('/')[-1]}": v for k, v in metrics.items()}
    out.update({"mae_pretrain/updates": float(n), "mae_pretrain/seconds": time.perf_counter() - t0})
    return out


def snapshot_path(run_dir: str | Path, step: int) -> Path:
    """Where :func:`fit` keeps the weights of update ``step`` (``offline.snapshot_every``)."""
    return Path(run_dir) / "snapshots" / f"step-{step:07d}.pt"


def snapshots(run_dir: str | Path) -> list[Path]:
    """The run's weight snapshots, in update order."""
    return sorted((Path(run_dir) / "snapshots").glob("step-*.pt"))


def load_model(path: str | Path, model: WorldModel, cfg: WM3CConfig) -> int:
    """Load the world model of checkpoint ``path`` (written for ``cfg``) into ``model``; its step."""
    payload = load_wm3c_checkpoint(path, cfg, RESUMABLE_KEYS)
    model.load_state_dict(payload["modules"]["world_model"])
    return int(payload["step"])
