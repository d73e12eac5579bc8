"""WM3C on Meta-World pixels, offline (``wm3c pretrain``): collect episodes, train the world model on them.

``pretrain`` collects episodes on a split's train tasks with the suite's reference agents (the
scripted expert and the uniform random agent, alternating, so the data holds both competent and
exploratory behaviour), truncated at ``episode_length`` agent steps, and trains the world model
offline on them with :func:`agents.wm3c.fit.fit`; the episodes are saved as ``episodes.npz``. The
expert reads the true state, so the collection envs are made with ``privileged=True``.
``pretrain(..., dataset=DIR)`` trains on a dataset of ``compenv dataset record`` instead
(:func:`dataset_episodes`): every episode of it, its tasks and tokens as recorded.
What a trained run's latents mean is drawn by ``wm3c intervene`` (:mod:`agents.wm3c.intervene`).
"""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

import compenv
from agents.common import plot_curves, seed_rngs
from agents.wm3c.config import WM3CConfig, resolve_encoder
from agents.wm3c.fit import RESUMABLE_KEYS, Sequences, create_run, fit
from agents.wm3c.world_model import WorldModel
from compenv.io import atomic_write_bytes, atomic_write_text

__all__ = ["collect", "dataset_episodes", "env_facts", "model_for", "pretrain", "to_sequences"]


def env_facts(task: str, **env_kwargs: Any) -> dict[str, int]:
    """What the model and the run record need to know of the suite's env, read from the env itself:
    the action size and the simulator steps per agent step (``action_repeat``)."""
    env = compenv.make(task, obs_mode="state", **env_kwargs)
    try:
        return {"action_dim": int(env.action_space.shape[0]), "action_repeat": int(env.unwrapped.action_repeat)}
    finally:
        env.close()


def collect(
    tasks: list[compenv.TaskSpec], episodes: int, length: int, size: int, seed: int, progress: bool = True
) -> dict[str, np.ndarray]:
    """``episodes`` episodes (tasks cycled, expert and random agents alternating) of ``length`` steps."""
    obs_all, act_all, rew_all, task_all = [], [], [], []
    expert, random_agent = compenv.ExpertAgent(), compenv.RandomAgent(seed=seed)
    envs: dict[str, Any] = {}
    try:
        for e in tqdm(range(episodes), desc="collect", disable=not progress, dynamic_ncols=True):
            spec = tasks[e % len(tasks)]
            env = envs.get(spec.name) or envs.setdefault(spec.name, compenv.make(spec.name, size=size, privileged=True))
            agent = expert if (e // len(tasks)) % 2 == 0 else random_agent
            agent.reset(spec)
            obs, info = env.reset(seed=seed + e)
            frames, actions, rewards = [obs], [], []
            for _ in range(length - 1):
                action = np.asarray(agent.act(obs, info), dtype=np.float32)
                obs, reward, terminated, truncated, info = env.step(action)
                frames.append(obs)
                actions.append(action)
                rewards.append(reward)
                if terminated or truncated:
                    break
            while len(frames) < length:  # an episode shorter than `length` (not the case at <= 250): repeat
                frames.append(frames[-1])
                actions.append(np.zeros(env.action_space.shape, np.float32))
                rewards.append(0.0)
            obs_all.append(np.stack(frames))
            act_all.append(np.stack(actions))
            rew_all.append(np.asarray(rewards, np.float32))
            task_all.append(spec.name)
    finally:
        for env in envs.values():
            env.close()
    return {
        "obs": np.stack(obs_all).astype(np.uint8),
        "actions": np.stack(act_all),
        "rewards": np.stack(rew_all),
        "tasks": np.asarray(task_all),
    }


def dataset_episodes(path: str, cfg: WM3CConfig, split: compenv.Split, progress: bool = True) -> dict[str, Any]:
    """The episodes of the dataset at ``path`` (``compenv dataset record``) in :func:`collect`'s layout,
    cut (or padded, as ``collect`` pads) to ``episode_length`` steps, with the dataset's own task
    names, token ids and success flags; and the env settings it was recorded with (``env_kwargs``).

    Refused, naming what differs: observations that are not the preset's ``image_size`` RGB pixels,
    and tasks that are not among ``split``'s train tasks.
    """
    import compenv.datasets

    ds = compenv.datasets.load(path)
    meta = compenv.datasets.metadata(ds)
    space, size = ds.observation_space, cfg.model.image_size
    shape = (size, size, 3)
    if getattr(space, "shape", None) != shape or getattr(space, "dtype", None) != np.uint8:
        raise ValueError(
            f"dataset {path!r} holds observations {space} (obs_mode {meta['obs_mode']}); the preset's "
            f"{cfg.model.encoder} encoder takes uint8 pixels of shape {shape}: record the dataset with "
            f"--obs-mode pixels --env size={size}, or train with --set image_size={getattr(space, 'shape', ('?',))[0]}"
        )
    outside = sorted(set(meta["tasks"]) - set(split.train))
    if outside:
        raise ValueError(
            f"dataset {path!r} holds tasks that are not train tasks of split {split.name!r}: {', '.join(outside)} "
            f"(it was recorded on the {meta['phase']} tasks of split {meta['split']!r}); pass that split with --split"
        )
    length = cfg.offline.episode_length
    obs_all, act_all, rew_all, task_all, tok_all, success_all = [], [], [], [], [], []
    for ep in tqdm(
        compenv.datasets.episodes(ds), total=ds.total_episodes, desc="dataset", disable=not progress, dynamic_ncols=True
    ):
        frames = np.asarray(ep.observations[:length], dtype=np.uint8)
        actions = np.asarray(ep.actions[: length - 1], dtype=np.float32)
        rewards = np.asarray(ep.rewards[: length - 1], dtype=np.float32)
        success = np.asarray(ep.success[: length - 1], dtype=bool)
        missing = length - len(frames)
        if missing > 0:  # an episode shorter than `length`: repeat its last frame, as collect does
            frames = np.concatenate([frames, np.repeat(frames[-1:], missing, axis=0)])
            actions = np.concatenate([actions, np.zeros((missing, actions.shape[1]), np.float32)])
            rewards = np.concatenate([rewards, np.zeros(missing, np.float32)])
            success = np.concatenate([success, np.zeros(missing, bool)])
        obs_all.append(frames)
        act_all.append(actions)
        rew_all.append(rewards)
        task_all.append(ep.task)
        tok_all.append(ep.token_ids)
        success_all.append(success)
    return {
        "obs": np.stack(obs_all),
        "actions": np.stack(act_all),
        "rewards": np.stack(rew_all),
        "tasks": np.asarray(task_all),
        "tokens": np.stack(tok_all).astype(np.int64),
        "success": np.stack(success_all),
        "env_kwargs": dict(meta["env_kwargs"]),
    }


def to_sequences(data: dict[str, np.ndarray], task_index: dict[str, int]) -> Sequences:
    """Collected episodes in the model's convention (``prev_action`` zero at the first step); the
    token ids are ``data["tokens"]`` where given (a dataset's), else the catalog's."""
    e, t = data["obs"].shape[:2]
    prev_action = torch.zeros(e, t, data["actions"].shape[-1])
    prev_action[:, 1:] = torch.as_tensor(data["actions"])
    reward = torch.zeros(e, t)
    reward[:, 1:] = torch.as_tensor(data["rewards"])
    specs = [compenv.get_task(str(n)) for n in data["tasks"]]
    return Sequences(
        obs=torch.as_tensor(data["obs"]),
        prev_action=prev_action,
        reward=reward,
        cont=torch.ones(e, t),
        task=torch.as_tensor([task_index[s.name] for s in specs]),
        tokens=torch.as_tensor(data["tokens"]) if "tokens" in data else torch.as_tensor([s.token_ids for s in specs]),
    )


def model_for(cfg: WM3CConfig, split: compenv.Split) -> tuple[WorldModel, dict[str, int]]:
    """A world model for ``split``'s Meta-World pixels, with a task-table row for each train and test task
    (test rows are trained at adaptation), and the task names' rows."""
    family = compenv.get_family(split.family)
    tasks = [t.name for t in split.tasks("train")] + [t.name for t in split.tasks("test")]
    index = {name: i for i, name in enumerate(tasks)}  # test tasks get rows too (trained at adaptation)
    shape = (cfg.model.image_size, cfg.model.image_size, 3)
    action_dim = env_facts(tasks[0])["action_dim"]
    return WorldModel(cfg, shape, action_dim, len(tasks), family.nvec.tolist()).to(cfg.run.device), index


def pretrain(
    cfg: WM3CConfig,
    out: str,
    *,
    split: str = "wm3c",
    resume: bool = False,
    progress: bool = True,
    force: bool = False,
    dataset: str | None = None,
):
    """Collect Meta-World pixel episodes on ``split``'s train tasks (or read those of ``dataset``, a
    ``compenv dataset record`` folder) and train the world model on them."""
    cfg = resolve_encoder(cfg, (cfg.model.image_size, cfg.model.image_size, 3))  # auto: the CNN
    if cfg.model.encoder not in ("cnn", "mae"):
        raise ValueError(
            f"Meta-World observations are pixels: pretrain needs encoder auto, cnn or mae, got {cfg.model.encoder!r}"
        )
    sp = compenv.load_split(split)
    if sp.family != "metaworld":
        raise ValueError(f"split {sp.name!r} is of family {sp.family!r}; pretrain needs a Meta-World split")
    seed_rngs(cfg.run.seed)
    data: dict[str, Any] | None = None
    if dataset is not None:  # read (and checked against the preset and the split) before the run folder is made
        dataset = str(Path(dataset).absolute())
        data = dataset_episodes(dataset, cfg, sp, progress)
    run = create_run(out, cfg, resume, RESUMABLE_KEYS, force=force)
    data_file, split_file = run.path / "episodes.npz", run.path / "split.json"
    if dataset is None and resume and not data_file.exists() and split_file.exists():
        dataset = json.loads(split_file.read_text()).get("dataset")  # a run trained on a dataset resumes on it
        if dataset is not None:
            data = dataset_episodes(dataset, cfg, sp, progress)
    env_kwargs: dict[str, Any] = {}
    if data is not None:
        env_kwargs = data.pop("env_kwargs")
    elif resume and data_file.exists():
        data = dict(np.load(data_file))
    else:
        data = collect(
            sp.tasks("train"),
            cfg.offline.episodes,
            cfg.offline.episode_length,
            cfg.model.image_size,
            cfg.run.seed,
            progress,
        )
        buffer = io.BytesIO()
        np.savez_compressed(buffer, **data)
        atomic_write_bytes(data_file, buffer.getvalue())
    model, index = model_for(cfg, sp)
    # the env the episodes came from: collect makes it with the suite's default action_repeat
    repeat = {k: v for k, v in env_kwargs.items() if k == "action_repeat"}
    meta = {"split": sp.name, "task_index": index, "action_repeat": env_facts(sp.train[0], **repeat)["action_repeat"]}
    if dataset is not None:
        meta["dataset"] = str(dataset)
    atomic_write_text(split_file, json.dumps(meta) + "\n")
    metrics = fit(model, to_sequences(data, index), cfg, run, resume=resume, progress=progress)
    keys = ("loss/total", "loss/rep", "loss/obs", "loss/reward", "loss/trans", "loss/mi", "loss/spar")
    plot_curves(run.metrics(), run.plots_dir / "losses.png", keys=keys)
    result = {"run": run, "metrics": metrics, "episodes": len(data["tasks"])}
    if "success" in data:
        result["success_rate"] = float(data["success"].any(axis=1).mean())
    return result
