"""WM3C on Meta-World pixels: offline pretraining (``wm3c pretrain``) and latent interventions (``wm3c intervene``).

``pretrain`` collects episodes on a split's train tasks with the suite's reference agents (the
scripted expert and the uniform random agent, alternating, so the data holds both competent and
exploratory behaviour), truncated at ``episode_length`` agent steps, and trains the world model
offline on them with :func:`agents.wm3c.train.fit`; the episodes are saved as ``episodes.npz``.

``intervene`` (the paper's figure 5) takes a trained run and two tasks, observes ``--context``
steps of one episode of each (random actions, same seed), and, in the last posterior state,
swaps one component's latent (its deterministic and stochastic parts) between the two tasks,
then decodes each with its own task embedding. Grid: rows original, object swapped, verb swapped;
columns the two tasks (each image is what the model draws for that column's task after the swap).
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
from agents.common import RunDir, config_from_dict, config_to_dict, plot_curves
from agents.wm3c.config import WM3CConfig
from agents.wm3c.train import AGENT, RESUMABLE_KEYS, Sequences, fit, load_model
from agents.wm3c.world_model import State, WorldModel
from compenv.io import atomic_write_bytes, atomic_write_text

__all__ = ["collect", "intervene", "pretrain"]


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


def to_sequences(data: dict[str, np.ndarray], task_index: dict[str, int]) -> Sequences:
    """Collected episodes in the model's convention (``prev_action`` zero at the first step)."""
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
        tokens=torch.as_tensor([s.token_ids for s in specs]),
    )


def _model_for(cfg: WM3CConfig, split: compenv.Split) -> tuple[WorldModel, dict[str, int]]:
    family = compenv.get_family(split.family)
    tasks = [t.name for t in split.tasks("train")] + [t.name for t in split.tasks("test")]
    index = {name: i for i, name in enumerate(tasks)}  # test tasks get rows too (trained at adaptation)
    shape = (cfg.image_size, cfg.image_size, 3)
    action_dim = env_facts(tasks[0])["action_dim"]
    return WorldModel(cfg, shape, action_dim, len(tasks), family.nvec.tolist()).to(cfg.device), index


def pretrain(cfg: WM3CConfig, out: str, split: str = "wm3c", resume: bool = False, progress: bool = True):
    """Collect Meta-World pixel episodes on ``split``'s train tasks and train the world model on them."""
    if cfg.encoder != "cnn":
        raise ValueError(f"Meta-World observations are pixels: pretrain needs encoder=cnn, got {cfg.encoder!r}")
    sp = compenv.load_split(split)
    if sp.family != "metaworld":
        raise ValueError(f"split {sp.name!r} is of family {sp.family!r}; pretrain needs a Meta-World split")
    torch.manual_seed(cfg.seed)
    run = RunDir.create(out, agent=AGENT, config=config_to_dict(cfg), resume=resume, ignore_keys=RESUMABLE_KEYS)
    data_file = run.path / "episodes.npz"
    if resume and data_file.exists():
        data = dict(np.load(data_file))
    else:
        data = collect(sp.tasks("train"), cfg.episodes, cfg.episode_length, cfg.image_size, cfg.seed, progress)
        buffer = io.BytesIO()
        np.savez_compressed(buffer, **data)
        atomic_write_bytes(data_file, buffer.getvalue())
    model, index = _model_for(cfg, sp)
    # the env the episodes came from: collect makes it with the suite's default action_repeat
    meta = {"split": sp.name, "task_index": index, "action_repeat": env_facts(sp.train[0])["action_repeat"]}
    atomic_write_text(run.path / "split.json", json.dumps(meta) + "\n")
    metrics = fit(model, to_sequences(data, index), cfg, run, resume=resume, progress=progress)
    keys = ("loss/total", "loss/rep", "loss/obs", "loss/reward", "loss/trans", "loss/mi", "loss/spar")
    plot_curves(run.metrics(), run.plots_dir / "losses.png", keys=keys)
    return {"run": run, "metrics": metrics, "episodes": len(data["tasks"])}


@torch.no_grad()
def intervene(run_dir: str, task_a: str, task_b: str, out: str | None = None, context: int = 8, seed: int = 0):
    """Swap the verb and the object components between ``task_a`` and ``task_b`` and decode (PNG grid)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    run = RunDir.open(run_dir, AGENT)
    cfg = config_from_dict(WM3CConfig, run.config())
    if not cfg.factorized:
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
        model, index = _model_for(cfg, sp)
        load_model(run.checkpoint_path, model, cfg)
        env_kwargs = {"size": cfg.image_size}
    if cfg.encoder != "cnn":
        raise ValueError(f"intervene decodes images: the run must observe pixels (encoder cnn), not {cfg.encoder!r}")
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
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110)
    plt.close(fig)
    path = Path(out) if out else run.path / f"intervene_{specs[0].name}_{specs[1].name}.png"
    atomic_write_bytes(path, buffer.getvalue())
    swapped = {
        label: float(np.abs(images[i].astype(float) - images[0].astype(float)).mean())
        for i, (label, _) in enumerate(rows)
    }
    return {"png": str(path), "mean_abs_pixel_change": swapped}
