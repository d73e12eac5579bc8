"""Pictures of the suite: a labelled grid of first frames, one per task."""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from tqdm import tqdm

from compenv.registration import make
from compenv.tasks.catalog import TaskSpec, get_task


def first_frames(
    tasks: Sequence[str | TaskSpec], size: int = 128, seed: int = 0, progress: bool = True, **env_kwargs
) -> list[np.ndarray]:
    """The first observation (upright RGB) of each task after ``reset(seed=seed)``."""
    frames = []
    for task in tqdm(tasks, desc="rendering tasks", unit="task", disable=not progress):
        env = make(get_task(task).name, size=size, obs_mode="pixels", **env_kwargs)
        try:
            obs, _ = env.reset(seed=seed)
        finally:
            env.close()
        frames.append(obs)
    return frames


def render_grid(
    tasks: Sequence[str | TaskSpec],
    path: str | os.PathLike,
    *,
    size: int = 128,
    columns: int = 10,
    seed: int = 0,
    kinds: dict[str, str] | None = None,
    progress: bool = True,
    **env_kwargs,
) -> Path:
    """Write a PNG grid of each task's first frame, labelled with its name and tokens.

    ``kinds`` (task -> "train"/"recombination"/"novel") colours the labels when given.
    """
    from compenv.io import pyplot, write_png

    plt = pyplot()
    specs = [get_task(t) for t in tasks]
    frames = first_frames(specs, size=size, seed=seed, progress=progress, **env_kwargs)
    columns = max(1, min(columns, len(specs)))
    rows = math.ceil(len(specs) / columns)
    # constrained layout sizes the gap above each row to its titles, so they clear the frames above
    fig, axes = plt.subplots(rows, columns, figsize=(1.9 * columns, 2.3 * rows), squeeze=False, layout="constrained")
    colours = {"train": "black", "recombination": "tab:blue", "novel": "tab:red"}
    for ax in axes.flat:
        ax.axis("off")
    for ax, spec, frame in zip(axes.flat, specs, frames, strict=False):
        ax.imshow(frame)
        tokens = ", ".join(spec.tokens.values())
        kind = (kinds or {}).get(spec.name)
        label = f"{spec.name}\n({tokens})" + (f"\n{kind}" if kind else "")
        ax.set_title(label, fontsize=7, color=colours.get(kind, "black"))
    return write_png(fig, path, dpi=100)


def record_video(
    task: str | TaskSpec,
    path: str | os.PathLike,
    agent: str = "expert",
    seed: int = 0,
    size: int | None = None,
    **env_kwargs,
) -> tuple[Path, dict]:
    """Record one episode of ``agent`` on ``task`` (upright ``render()`` frames) as .mp4 or .gif."""
    import imageio.v2 as imageio

    from compenv.eval.adapters import as_agent
    from compenv.eval.agent_api import is_privileged, start_episode
    from compenv.eval.stamp import family_env_kwargs
    from compenv.io import atomic_path

    path = Path(path)
    if path.suffix not in (".mp4", ".gif"):
        raise ValueError(f"video file must end in .mp4 or .gif, got {path.name!r}")
    spec = get_task(task)
    policy = as_agent(agent, seed=seed)
    # the true state in info only for an agent that reads it (the expert), as in the evaluation protocol
    env_kwargs = family_env_kwargs(
        spec.family, env_kwargs, is_privileged(policy) or env_kwargs.get("privileged", False)
    )
    env = make(spec.name, obs_mode="state", render_mode="rgb_array", render_size=size or 256, **env_kwargs)
    try:
        start_episode(policy, spec)
        obs, info = env.reset(seed=seed)
        frames, total, first, done = [env.render()], 0.0, None, False
        while not done:
            obs, reward, terminated, truncated, info = env.step(policy.act(obs, info))
            frames.append(env.render())
            total += float(reward)
            if first is None and info["success"]:
                first = len(frames) - 1
            done = terminated or truncated
        fps = env.metadata["render_fps"]
    finally:
        env.close()
    with atomic_path(path) as tmp:
        if path.suffix == ".mp4":
            imageio.mimwrite(tmp, frames, fps=fps, macro_block_size=1)
        else:
            imageio.mimwrite(tmp, frames, duration=1000 / fps, loop=0)
    return path, {"success": first is not None, "first_success_step": first, "length": len(frames) - 1, "return": total}
