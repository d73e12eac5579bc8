"""Latent interventions on a trained WM3C run (``wm3c intervene``, the paper's figure 5).

:func:`intervene` takes a trained run (``wm3c train`` on pixels, or ``wm3c pretrain``) and two
tasks, observes ``context`` steps of one episode of each (random actions, same seed), and, in the
last posterior state, swaps one component's latent (its deterministic and stochastic parts) between
the two tasks, then decodes each with its own task embedding. Grid: rows original, object swapped,
verb swapped; columns the two tasks (each image is what the model draws for that column's task
after the swap).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

import compenv
from agents.common import RunDir
from agents.wm3c.config import wm3c_config_from_dict
from agents.wm3c.fit import AGENT, load_model
from agents.wm3c.pretrain import model_for
from agents.wm3c.world_model import State
from compenv.io import pyplot, write_png

__all__ = ["gap_left", "intervene"]


@torch.no_grad()
def intervene(run_dir: str, task_a: str, task_b: str, out: str | None = None, context: int = 8, seed: int = 0):
    """Swap the verb and the object components between ``task_a`` and ``task_b`` and decode (PNG grid)."""
    plt = pyplot()
    run = RunDir.open(run_dir, AGENT)
    cfg = wm3c_config_from_dict(run.config())
    if not cfg.model.factorized:
        raise ValueError("intervene swaps components: the run must be factorized (factorized=true)")
    if (run.path / "train.json").exists():  # a `wm3c train` run (the agent, trained online)
        from agents.wm3c.agent import load_agent

        agent = load_agent(run.path)
        model, sp = agent.model, compenv.load_split(agent.train_meta["split"])
        index = {name: i for i, name in enumerate(agent.tasks)}
        env_kwargs = dict(agent.train_meta["env_kwargs"])
    else:  # a `wm3c pretrain` run (offline)
        info = json.loads((run.path / "split.json").read_text())
        sp = compenv.load_split(info["split"])
        model, index = model_for(cfg, sp)
        load_model(run.checkpoint_path, model, cfg)
        env_kwargs = {"size": cfg.model.image_size}
    if cfg.model.encoder not in ("cnn", "mae"):
        raise ValueError(
            f"intervene decodes images: the run must observe pixels (encoder cnn or mae), not {cfg.model.encoder!r}"
        )
    model.eval()
    specs = [compenv.get_task(t) for t in (task_a, task_b)]
    for spec in specs:
        if spec.name not in index:
            raise ValueError(f"task {spec.name!r} is not in split {sp.name!r}; known: {', '.join(index)}")
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1, 1, (context, model.action_dim)).astype(np.float32)
    frames = []
    for spec in specs:
        env = compenv.make(spec.name, **env_kwargs)
        obs, _ = env.reset(seed=seed)
        seq = [obs]
        for a in actions[:-1]:
            obs, *_ = env.step(a)
            seq.append(obs)
        env.close()
        frames.append(np.stack(seq))
    obs = torch.as_tensor(np.stack(frames))
    prev_action = torch.zeros(2, context, model.action_dim)
    prev_action[:, 1:] = torch.as_tensor(actions[:-1])
    is_first = torch.zeros(2, context)
    is_first[:, 0] = 1
    tokens = torch.as_tensor([s.token_ids for s in specs])
    post, _ = model.observe(obs, prev_action, is_first, tokens, sample=False)
    last = State(post.deter[:, -1], post.stoch[:, -1], post.logits[:, -1])
    task = torch.as_tensor([index[s.name] for s in specs])
    components = list(compenv.get_family(sp.family).components)
    rows = [
        ("original", None),
        ("object swapped", components.index("object")),
        ("verb swapped", components.index("verb")),
    ]
    images = []
    for _, comp in rows:
        state = State(last.deter.clone(), last.stoch.clone(), last.logits.clone())
        if comp is not None:
            for field in ("deter", "stoch", "logits"):
                getattr(state, field)[:, comp] = getattr(last, field)[[1, 0], comp]
        images.append(model.decode(state, task)["obs"].numpy())
    fig, axes = plt.subplots(len(rows) + 1, 2, figsize=(4.4, 2.2 * (len(rows) + 1)))
    for j, spec in enumerate(specs):
        axes[0, j].imshow(frames[j][-1])
        axes[0, j].set_title(f"{spec.name}\n(observed)", fontsize=8)
        for i, (label, _) in enumerate(rows):
            axes[i + 1, j].imshow(images[i][j])
            axes[i + 1, j].set_title(label, fontsize=8)
    for ax in axes.flat:
        ax.axis("off")
    fig.tight_layout()
    path = Path(out) if out else run.path / f"intervene_{specs[0].name}_{specs[1].name}.png"
    write_png(fig, path, dpi=110)
    swapped = {
        label: float(np.abs(images[i].astype(float) - images[0].astype(float)).mean())
        for i, (label, _) in enumerate(rows)
    }
    toward = {label: gap_left(images[i], images[0]) for i, (label, _) in enumerate(rows) if i}
    return {"png": str(path), "mean_abs_pixel_change": swapped, "gap_left": toward}


def gap_left(swapped: np.ndarray, original: np.ndarray) -> dict[str, float]:
    """How far each column's decode after a swap is from the *other* column's original decode, as a
    fraction of how far its own original decode was (mean absolute pixel difference): 1 when the swap
    moved nothing, 0 when it drew the other task's picture, between when it moved part of the way.
    ``swapped`` and ``original``: the two columns' decodes, shape (2, H, W, C)."""
    swapped, original = swapped.astype(float), original.astype(float)
    out = {}
    for j, other in ((0, 1), (1, 0)):
        base = np.abs(original[j] - original[other]).mean()
        out[f"column {j}"] = float(np.abs(swapped[j] - original[other]).mean() / base) if base > 0 else float("nan")
    return out
