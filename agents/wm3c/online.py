"""Online training of WM3C: act in a vector env, replay, update world model and behaviour alternately.

``wm3c train`` (:func:`train`) runs every train task of a split at once, one sub-environment per
task. ``steps``, ``prefill``, ``eval_every`` and ``checkpoint_every`` count **environment steps**
(summed over sub-environments, as the paper's 5M does). The schedule is DreamerV3's: ``prefill``
env steps of uniform random actions, then ``train_ratio`` replayed steps per env step, i.e.
``train_ratio / (batch_size * batch_length)`` updates per env step, each a world-model update
followed by a behaviour update on the posterior states of that batch.

The loop itself (:class:`agents.wm3c.loop.OnlineLoop`) is shared with adaptation
(:mod:`agents.wm3c.adapt`), which runs it on one test task with some parameters frozen.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm import tqdm

import compenv
from agents.common import MetricLogger, RunDir, config_to_dict, restore_rng_state, save_checkpoint, seed_rngs
from agents.wm3c.agent import WM3CAgent
from agents.wm3c.compiled import PRECISIONS, CompileTimer, setup_compile
from agents.wm3c.config import WM3CConfig
from agents.wm3c.fit import create_run, load_wm3c_checkpoint
from agents.wm3c.loop import AGENT, RESUMABLE_KEYS, OnlineLoop, agent_config, build_agent_parts, resolve_device
from agents.wm3c.replay import EpisodeReplay
from compenv.io import atomic_write_text

__all__ = ["train"]


# ---------------------------------------------------------------------------------- wm3c train
def _train_tasks(split: compenv.Split, tasks: list[str] | None) -> list[compenv.TaskSpec]:
    specs = split.tasks("train")
    if not tasks:
        return specs
    names = [compenv.get_task(t).name for t in tasks]
    missing = [n for n in names if n not in {s.name for s in specs}]
    if missing:
        raise ValueError(
            f"not train tasks of split {split.name!r}: {missing}; its train tasks: {[s.name for s in specs]}"
        )
    return [s for s in specs if s.name in names]


def train(
    cfg: WM3CConfig,
    out: str | Path,
    *,
    split: str = "wm3c",
    tasks: list[str] | None = None,
    env_kwargs: dict[str, Any] | None = None,
    resume: bool = False,
    force: bool = False,
    progress: bool = True,
    vectorization_mode: str = "sync",
    compile_mode: str = "auto",
    precision: str = "float32",
) -> dict[str, Any]:
    """Train WM3C online on the train tasks of ``split`` (or the named subset) for ``cfg.run.steps`` env steps.

    ``compile_mode``: ``auto``, ``on`` or ``off``, whether the update's loops run through torch.compile
    (:mod:`agents.wm3c.compiled`); what was asked and what ran, the intra-op threads and the compile
    time (the first update's) are stamped in ``run.json`` under ``"speed"``, with ``precision``
    (``float32``, or ``bf16``: the update under bfloat16 autocast, meant for GPUs).

    Writes to ``out``: ``config.yaml``, ``run.json`` (the command, versions, ``speed``), ``train.json``
    (split, tasks, env settings), metrics
    (JSONL/CSV/TensorBoard), ``checkpoint.pt`` (every ``checkpoint_every`` env steps and at exit),
    ``replay/`` (one file per episode) and ``evals/`` (a protocol report per evaluation). Returns
    a summary (env steps, updates, last evaluation).
    """
    cfg.run.device = resolve_device(cfg.run.device)
    seed_rngs(cfg.run.seed)
    sp = compenv.load_split(split)
    specs = _train_tasks(sp, tasks)
    env_kwargs = dict(env_kwargs or {})
    meta = {"split": sp.name, "split_digest": sp.digest, "tasks": [s.name for s in specs], "env_kwargs": env_kwargs}
    vec = compenv.make_task_vec(
        specs, vectorization_mode, vector_kwargs={"autoreset_mode": gym.vector.AutoresetMode.SAME_STEP}, **env_kwargs
    )
    try:
        # the env settings and the config must fit each other before a run folder is made
        cfg = agent_config(cfg, vec.single_observation_space)  # encoder auto: the one the env's space needs
        config = config_to_dict(cfg)
        model, behavior = build_agent_parts(
            cfg, vec.single_observation_space, vec.single_action_space, len(specs), sp.family
        )
        if precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
        speed = setup_compile(compile_mode, cfg.run.device, [model, behavior], echo=tqdm.write)
        speed["precision"] = precision
        run = create_run(out, cfg, resume, RESUMABLE_KEYS, force=force)
        _write_meta(run, meta, resume)
        run.stamp("speed", dict(speed))
        timer = CompileTimer(speed)
        replay = EpisodeReplay(cfg.run.replay_capacity, run.path / "replay")
        tokens = np.stack([np.asarray(s.token_ids) for s in specs])
        loop = OnlineLoop(
            cfg,
            model,
            behavior,
            replay,
            vec,
            task_ids=list(range(len(specs))),
            tokens=tokens,
            seed=cfg.run.seed,
            prefill=cfg.run.prefill,
        )
        loop.precision, loop.progress = precision, progress
        resume_step = None
        if resume and run.checkpoint_path.exists():
            payload = load_wm3c_checkpoint(run.checkpoint_path, cfg, RESUMABLE_KEYS, map_location=cfg.run.device)
            model.load_state_dict(payload["modules"]["world_model"])
            behavior.load_state_dict(payload["modules"]["behavior"])
            for name, opt in loop.optimizers.items():
                opt.load_state_dict(payload["optimizers"][name])
            restore_rng_state(payload["rng"])
            loop.load_extra_state(payload["extra"])
            replay.load(int(payload["extra"]["replay_added"]))
            resume_step = loop.state.env_steps
        elif replay.folder is not None and replay.folder.exists():
            for stale in replay.folder.glob("*.npz"):  # a run killed before its first checkpoint
                stale.unlink()
        logger = MetricLogger(run, resume_step=resume_step)
        agent_meta = {"tasks": meta["tasks"], "family": sp.family, "env_kwargs": env_kwargs, "split": sp.name}

        def snapshot() -> WM3CAgent:
            return WM3CAgent(
                model,
                behavior,
                cfg,
                meta["tasks"],
                sp.family,
                env_kwargs=env_kwargs,
                source=str(run.path),
                step=loop.state.env_steps,
                deterministic=cfg.run.eval_policy == "mode",
            )

        def checkpoint() -> None:
            extra = loop.extra_state() | {"meta": agent_meta}
            save_checkpoint(
                run.checkpoint_path,
                agent=AGENT,
                config=config,
                step=loop.state.env_steps,
                modules={"world_model": model, "behavior": behavior},
                optimizers=loop.optimizers,
                extra=extra,
            )

        last_eval: dict[str, Any] = {}

        def evaluate(step: int) -> dict[str, float]:
            row = {}
            for phase in ("train", "test"):
                if phase == "test" and not sp.tasks("test"):
                    continue
                only = [s.name for s in specs] if phase == "train" else None
                report = compenv.evaluate(
                    snapshot(),
                    sp,
                    phase=phase,
                    episodes=cfg.run.eval_episodes_per_task,
                    seed=cfg.run.eval_seed,
                    run=f"seed{cfg.run.seed}",
                    tasks=only,
                    progress=False,
                    **env_kwargs,
                )
                report.to_json(run.path / "evals" / f"step{step:09d}-{phase}.json")
                per_task = report.per_task()
                for task, v in per_task.items():
                    if v.get("success") is not None:  # CompSynth has no success: return only
                        row[f"eval_task/{task}/success"] = float(v["success"])
                    row[f"eval_task/{task}/return"] = float(v["mean_return"])
                for what in ("success", "return"):
                    values = [row[f"eval_task/{t}/{what}"] for t in per_task if f"eval_task/{t}/{what}" in row]
                    if values:
                        row[f"eval/{phase}_{what}"] = float(np.mean(values))
            last_eval.clear()
            last_eval.update(row)
            return row

        loop.start(cfg.run.seed * 100_003 + loop.state.env_steps)
        bar = tqdm(
            total=cfg.run.steps,
            initial=min(loop.state.env_steps, cfg.run.steps),
            desc="wm3c train",
            unit="step",
            disable=not progress,
            dynamic_ncols=True,
        )
        t0, u0 = time.perf_counter(), loop.state.updates
        next_log = _next(loop.state.env_steps, cfg.run.log_every)
        next_eval = _next(loop.state.env_steps, cfg.run.eval_every) if cfg.run.eval_every else None
        next_ckpt = _next(loop.state.env_steps, cfg.run.checkpoint_every)
        metrics: dict[str, float] = {}
        try:
            while loop.state.env_steps < cfg.run.steps:
                loop.env_step()
                for _ in range(loop.due_updates()):
                    with timer:  # the first update of a compiled run compiles its steps
                        metrics = loop.update()
                    if "mae_pretrain/updates" in metrics:  # the MAE-only updates ran before this first update
                        pre = {k: metrics.pop(k) for k in [k for k in metrics if k.startswith("mae_pretrain/")]}
                        logger.log(loop.state.env_steps, pre)  # their row only, not again in the next log row
                    if "compile_s" in speed and not timer.pending and not timer.stamped:
                        timer.stamped = True
                        run.stamp("speed", dict(speed))
                        tqdm.write(f"wm3c: compiled the update in {speed['compile_s']:.1f} s (the first update)")
                step = loop.state.env_steps
                bar.update(loop.n)
                if step >= next_log:
                    next_log = _next(step, cfg.run.log_every)
                    elapsed = time.perf_counter() - t0 - speed.get("compile_s", 0.0)
                    row = dict(metrics)
                    row.update(
                        {
                            "train/updates": loop.state.updates,
                            "train/episodes": loop.state.episodes,
                            "train/return": float(np.mean(loop.state.returns)) if loop.state.returns else math.nan,
                            "speed/updates_per_s": (loop.state.updates - u0) / max(elapsed, 1e-9),
                            "replay/bytes_per_step": replay.bytes_per_step(),
                            "replay/steps": replay.steps,
                        }
                    )
                    logger.log(step, row)
                    post = {"upd/s": f"{row['speed/updates_per_s']:.1f}", "ret": f"{row['train/return']:.2f}"}
                    if last_eval:
                        post["succ"] = f"{last_eval.get('eval/train_success', math.nan):.2f}"
                    bar.set_postfix(post)
                if next_eval is not None and step >= next_eval:
                    next_eval = _next(step, cfg.run.eval_every)
                    logger.log(step, evaluate(step))
                if step >= next_ckpt:
                    next_ckpt = _next(step, cfg.run.checkpoint_every)
                    checkpoint()
            checkpoint()
            if cfg.run.eval_every and loop.state.env_steps not in _eval_steps(run):
                logger.log(loop.state.env_steps, evaluate(loop.state.env_steps))
        finally:
            bar.close()
            logger.close()
    finally:
        vec.close()
    return {
        "env_steps": loop.state.env_steps,
        "updates": loop.state.updates,
        "episodes": loop.state.episodes,
        "replay_bytes_per_step": replay.bytes_per_step(),
        "eval": last_eval,
        "metrics": metrics,
    }


def _next(step: int, every: int) -> int:
    return (step // every + 1) * every


def _eval_steps(run: RunDir) -> set[int]:
    folder = run.path / "evals"
    return {int(p.stem[4:13]) for p in folder.glob("step*-train.json")} if folder.exists() else set()


def _write_meta(run: RunDir, meta: dict[str, Any], resume: bool) -> None:
    path = run.path / "train.json"
    if resume and path.exists():
        old = json.loads(path.read_text())
        if old != meta:
            raise ValueError(
                f"cannot resume {str(run.path)!r} with another split, tasks or env settings: "
                f"it has {old}, asked for {meta}"
            )
    atomic_write_text(path, json.dumps(meta, indent=2) + "\n")
