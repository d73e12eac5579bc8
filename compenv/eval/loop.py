"""The episode loop: a chunk of tasks side by side in one vector env, every episode of an :class:`EpisodePlan`.

Episodes are fixed by ``(split digest, task, episode index, seed)`` (:func:`episode_seed`): every
agent meets the same initial states. Each task's agent copy (or one batched agent for the chunk)
is told when an episode starts, asked for an action at every step, and its actions are checked
against the action space before the env takes them; the true state is dropped from the info of
an unprivileged agent (``plan.hide``).
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from compenv.envs.vector import make_task_vec
from compenv.eval.agent_api import acts_batched, copy_of, per_env_copies, start_episode
from compenv.eval.report import EpisodeRecord
from compenv.eval.stamp import scored_by
from compenv.tasks.catalog import TaskSpec


class AgentActionError(RuntimeError):
    """An agent returned an action the environment cannot take."""


def episode_seed(digest: str, task: str, episode: int, seed: int) -> int:
    """The reset seed of one episode, a function of the split's content, the task, the index and the seed."""
    blob = f"{digest}|{task}|{episode}|{seed}".encode()
    return int.from_bytes(hashlib.sha256(blob).digest()[:4], "little") & 0x7FFFFFFF


@dataclass(frozen=True)
class EpisodePlan:
    """What every task of a chunk plays: ``episodes`` episodes under evaluation seed ``seed`` of the split
    of content ``digest``, in envs made with ``env_kwargs`` (vectorized with ``mode``).

    ``batched``: a batched agent acts for the whole chunk (:func:`~compenv.eval.agent_api.acts_batched`);
    ``hide``: the info keys the agent must not read (the true state of an unprivileged agent);
    ``skip``: the ``(task, episode)`` pairs already recorded (a resumed evaluation), not run again;
    ``video``: the first ``video`` episodes of each task are recorded (``render()`` frames, the envs'
    camera) as :func:`video_path` in ``video_dir``.
    """

    episodes: int
    seed: int
    digest: str
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    mode: str = "sync"
    batched: bool = False
    hide: tuple[str, ...] = ()
    skip: frozenset[tuple[str, int]] = frozenset()
    video: int = 0
    video_dir: str | None = None


def video_path(folder: str | Path, task: str, episode: int) -> Path:
    """Where the video of one episode goes: ``FOLDER/TASK-EPISODE.mp4``."""
    return Path(folder) / f"{task}-{episode}.mp4"


def write_video(path: Path, frames: Sequence[np.ndarray], fps: int) -> None:
    """Write ``frames`` as an mp4 atomically (H.264 through imageio-ffmpeg)."""
    import imageio.v2 as imageio

    from compenv.io import atomic_path

    with atomic_path(path) as tmp:
        imageio.mimwrite(tmp, list(frames), fps=fps, macro_block_size=1)


def _slot(value: Any, i: int) -> Any:
    if isinstance(value, dict):
        return {k: _slot(v, i) for k, v in value.items()}
    return value[i]


def _slot_info(info: dict[str, Any], i: int, hide: Sequence[str] = ()) -> dict[str, Any]:
    return {k: _slot(v, i) for k, v in info.items() if not k.startswith("_") and k not in hide}


def _checked_action(action: Any, space: gym.Space, task: str, step: int, episode: int) -> np.ndarray:
    """The agent's action as the env's action space wants it, or an error naming task and step."""
    where = f"task {task!r}, episode {episode}, step {step}"
    if isinstance(space, gym.spaces.Discrete):
        arr = np.asarray(action)
        if arr.size != 1 or not np.issubdtype(arr.dtype, np.integer) or not space.contains(int(arr.reshape(()))):
            raise AgentActionError(f"{where}: the agent returned {action!r}; expected an int in [0, {space.n})")
        return arr.reshape(()).astype(np.int64)
    try:
        arr = np.asarray(action, dtype=space.dtype)
    except (TypeError, ValueError) as err:
        raise AgentActionError(f"{where}: the agent returned {action!r}, not an array of shape {space.shape}") from err
    if arr.shape != space.shape:
        raise AgentActionError(f"{where}: the agent returned an action of shape {arr.shape}; expected {space.shape}")
    if not np.all(np.isfinite(arr)):
        raise AgentActionError(f"{where}: the agent returned a non-finite action {arr.tolist()}")
    return arr


def _batch_actions(
    agent: Any,
    obs: Any,
    info: dict[str, Any],
    done: np.ndarray,
    *,
    space: gym.Space,
    specs: Sequence[TaskSpec],
    lengths: np.ndarray,
    episode: int,
    hide: Sequence[str] = (),
) -> np.ndarray:
    """One ``act_batch`` call for all the envs; the actions of envs whose episode ended are dropped."""
    n = len(specs)
    where = f"tasks {[s.name for s in specs]}, episode {episode}, step {int(lengths.max()) + 1}"
    raw = np.asarray(agent.act_batch(obs, [_slot_info(info, j, hide) for j in range(n)]))
    if raw.shape[:1] != (n,):
        raise AgentActionError(f"{where}: act_batch returned actions of shape {raw.shape}; expected ({n}, ...)")
    actions = np.zeros((n, *space.shape), dtype=space.dtype)
    for j in np.flatnonzero(~done):
        actions[j] = _checked_action(raw[j], space, specs[j].name, int(lengths[j]) + 1, episode)
    return actions


def run_chunk(
    agent: Any,
    specs: Sequence[TaskSpec],
    plan: EpisodePlan,
    bar: Any,
    on_episode: Callable[[EpisodeRecord], None] | None = None,
) -> list[EpisodeRecord]:
    """Every episode of ``plan`` on the tasks ``specs``, side by side in one vector env; ``bar`` (a tqdm
    bar, or anything with ``update`` and ``set_postfix_str``) counts the finished episodes, and
    ``on_episode`` is handed each record as its episode ends.

    The caller's agent is never changed: each task gets a copy of it (a stateful agent, one with
    ``reset``), or a batched agent one copy for the chunk. Episodes in ``plan.skip`` are not run:
    their env is reset with the others' and left out of the stepping.
    """
    n = len(specs)
    with_success = [scored_by(s.family) == "success" for s in specs]
    batched = plan.batched and acts_batched(agent)
    agents = per_env_copies(agent, 1 if batched else n)
    if batched and agents[0] is agent:
        agents = [copy_of(agent)]
    env_kwargs = dict(plan.env_kwargs, render_mode="rgb_array") if plan.video else plan.env_kwargs
    vec = make_task_vec(specs, plan.mode, **env_kwargs)
    space = vec.single_action_space
    records: list[EpisodeRecord] = []
    interrupted = False
    try:
        for ep in range(plan.episodes):
            active = np.array([(s.name, ep) not in plan.skip for s in specs])
            if not active.any():
                continue
            bar.set_postfix_str(f"{', '.join(s.name for s in specs)[:60]} ep {ep + 1}/{plan.episodes}")
            seeds = [episode_seed(plan.digest, s.name, ep, plan.seed) for s in specs]
            if batched:
                agents[0].start_batch(list(specs))
            else:
                for j in np.flatnonzero(active):
                    start_episode(agents[j], specs[j])
            # Meta-World's 50 pre-sampled variations: episode i meets variation i % 50, on every task
            options = {"variation": ep % 50} if plan.env_kwargs.get("variations") == "metaworld" else None
            obs, info = vec.reset(seed=seeds, options=options)
            done = ~active
            returns, lengths = np.zeros(n), np.zeros(n, dtype=int)
            first: list[int | None] = [None] * n
            last = [False] * n  # the success flag of each env's latest step
            filming = ep < plan.video
            frames: list[list[np.ndarray]] = [[f] for f in vec.call("render")] if filming else []
            while not done.all():
                if batched:
                    where = {"space": space, "specs": specs, "lengths": lengths, "episode": ep, "hide": plan.hide}
                    actions = _batch_actions(agents[0], obs, info, done, **where)
                else:
                    actions = np.zeros((n, *space.shape), dtype=space.dtype)
                    for j in range(n):
                        if not done[j]:
                            raw = agents[j].act(_slot(obs, j), _slot_info(info, j, plan.hide))
                            actions[j] = _checked_action(raw, space, specs[j].name, int(lengths[j]) + 1, ep)
                obs, reward, terminated, truncated, info = vec.step(actions)
                if filming:
                    shot = vec.call("render")
                    for j in np.flatnonzero(~done):
                        frames[j].append(shot[j])
                for j in np.flatnonzero(~done):
                    returns[j] += float(reward[j])
                    lengths[j] += 1
                    if with_success[j]:
                        last[j] = bool(info["success"][j])
                        if first[j] is None and last[j]:
                            first[j] = int(lengths[j])
                    done[j] = bool(terminated[j] or truncated[j])
                    if done[j]:
                        record = EpisodeRecord(
                            task=specs[j].name,
                            episode=ep,
                            seed=plan.seed,
                            reset_seed=seeds[j],
                            success=(first[j] is not None) if with_success[j] else None,
                            episode_return=float(returns[j]),
                            length=int(lengths[j]),
                            first_success_step=first[j],
                            final_success=last[j] if with_success[j] else None,
                        )
                        records.append(record)
                        if filming:
                            fps = int(vec.metadata.get("render_fps", 40))
                            write_video(video_path(plan.video_dir, specs[j].name, ep), frames[j], fps)
                            frames[j] = []
                        if on_episode is not None:
                            on_episode(record)
                        bar.update(1)
    except KeyboardInterrupt:
        interrupted = True
        raise
    finally:
        # after an interruption the async workers may be gone (Ctrl-C reaches them too): do not wait for them
        vec.close(**({"terminate": True} if interrupted and plan.mode == "async" else {}))
    return records
