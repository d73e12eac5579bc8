"""The paper's identification experiment on CompSynth (section "Synthetic Data", figure 3).

1. Generate random-policy rollouts of the 24 train tasks of split ``synthetic`` and train the world
   model offline on them (:func:`agents.wm3c.fit.fit`).
2. **Block R^2 on train tasks**: on held-out train-task episodes, read out each component's block
   (see :meth:`WorldModel.component_features`; contiguous equal slices for the unfactorized
   baseline) and regress every true component on every block (``compenv.block_r2``, with fit and
   held-out sets and CV folds that keep each episode whole, so neighbouring steps never straddle a
   split). ``block_features`` says what a block is (:meth:`WorldModel.component_features`):
   ``state`` (default), the component's deterministic state ``h_i`` and the one-hot most likely
   class of each of its stochastic variables, i.e. the component's whole latent as the decoders and
   the transition model read it; ``mode``, those one-hots alone; ``probs``, the posterior class
   probabilities. All three are scored (``block_r2_<kind>.json``, ``by_features`` in the summary).
   They differ: ``h_i`` holds the predictable part of ``c_i``, the one-hots the rest; and the
   probabilities are smooth functions of the whole observation, from which a kernel regressor on
   standardized features reads any component out of probability changes far too small to alter a
   single sample, information the model itself never passes on.
3. **Imagination R^2 on the 3 unseen test tasks**: the posterior of the first observation only, then
   the transition model under the episode's actions and the test task's tokens, no further
   observations; each imagined block is mapped to the true component by a regressor fitted on
   train-task posteriors (``compenv.imagination_r2``). Both sides use the same features, with the
   *most likely class* of each variable (one-hot) in place of probabilities: prior probabilities
   are spread out where posterior ones are sharp, and a regressor fitted on one lies off the other,
   while the modes of both live on the same one-hot corners (what it measured: docs/results.md,
   "Findings behind the WM3C config and presets").

Outputs in the run folder: ``block_r2.json/.png`` (the chosen features) and
``block_r2_<other kind>.json/.png``, ``imagination_r2.json/.png``, ``identification.json``
(summary), ``plots/losses.png``, the metric logs, the checkpoint and ``obs_normalizer.npz``, the
map the model's observations went through (:func:`load_observation_normalizer`); with
``offline.snapshot_every``, ``snapshots/`` and ``identification_curve.json/.png``
(:func:`identification_curve`).

Over 400 lines, for a reason: it is one experiment end to end, its steps in the order the paper's
figure reads them (data, fit, block R^2, imagination R^2, what they are compared with, the curve);
the model, the fitting and the regressions live in their own modules.
"""

from __future__ import annotations

import copy
import io
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

import compenv
from agents.common import plot_curves, seed_rngs
from agents.wm3c.config import WM3CConfig, resolve_encoder
from agents.wm3c.fit import RESUMABLE_KEYS, Sequences, create_run, fit, load_model, snapshots
from agents.wm3c.world_model import WorldModel
from compenv.io import atomic_write_bytes, atomic_write_text, pyplot, write_png

SPLIT = "synthetic"

NORMALIZER_FILE = "obs_normalizer.npz"

__all__ = [
    "NORMALIZER_FILE",
    "identify",
    "load_observation_normalizer",
    "observation_normalizer",
    "rollouts_to_sequences",
    "save_observation_normalizer",
]


def observation_normalizer(observations: np.ndarray, kind: str) -> tuple[np.ndarray, np.ndarray] | None:
    """``(mean, matrix)`` with which ``(obs - mean) @ matrix`` normalizes ``observations (..., d)``.

    ``kind``: ``"none"`` (returns None), ``"standardize"`` (``matrix`` diagonal, one over each dim's
    std) or ``"whiten"`` (ZCA, ``matrix = C^{-1/2}`` of the covariance ``C``: zero mean, identity
    covariance, and the closest such map to the identity).
    """
    if kind == "none":
        return None
    flat = np.asarray(observations, dtype=np.float64).reshape(-1, np.shape(observations)[-1])
    mean = flat.mean(0)
    if kind == "standardize":
        return mean, np.diag(1.0 / (flat.std(0) + 1e-8))
    if kind == "whiten":
        values, vectors = np.linalg.eigh(np.cov(flat, rowvar=False, bias=True))
        return mean, (vectors / np.sqrt(values + 1e-8)) @ vectors.T
    raise ValueError(f"unknown observation normalization {kind!r}; allowed: none, standardize, whiten")


def save_observation_normalizer(path: str | Path, kind: str, normalizer) -> Path:
    """Write ``normalizer`` (of :func:`observation_normalizer`, made with ``kind``) to ``path`` atomically."""
    buffer = io.BytesIO()
    arrays = {} if normalizer is None else {"mean": normalizer[0], "matrix": normalizer[1]}
    np.savez(buffer, kind=np.asarray(kind), **arrays)
    return atomic_write_bytes(path, buffer.getvalue())


def load_observation_normalizer(path: str | Path) -> tuple[np.ndarray, np.ndarray] | None:
    """The normalizer a run saved with :func:`save_observation_normalizer` (None: raw observations).

    A run folder holds it as ``NORMALIZER_FILE``: the model was trained on observations mapped by it,
    so any new observation fed to that model must be mapped the same way.
    """
    path = Path(path)
    if path.is_dir():
        path = path / NORMALIZER_FILE
    if not path.exists():
        raise FileNotFoundError(f"no observation normalizer at {str(path)!r} (written by wm3c identify)")
    with np.load(path, allow_pickle=False) as f:
        kind = str(f["kind"])
        if kind == "none":
            return None
        return f["mean"], f["matrix"]


def rollouts_to_sequences(ro, task_index: dict[str, int], n_actions: int, normalizer=None) -> Sequences:
    """CompSynth :class:`Rollouts` in the model's convention (``T + 1`` steps per episode).

    ``normalizer``: ``(mean, matrix)`` of :func:`observation_normalizer` (None: raw observations).
    """
    e, t = ro.actions.shape
    obs = ro.observations
    if normalizer is not None:
        obs = (obs - normalizer[0]) @ normalizer[1]
    obs = torch.as_tensor(obs, dtype=torch.float32)
    prev_action = torch.zeros(e, t + 1, n_actions)
    prev_action[:, 1:] = F.one_hot(torch.as_tensor(ro.actions), n_actions).float()
    reward = torch.zeros(e, t + 1)
    reward[:, 1:] = torch.as_tensor(ro.rewards)
    return Sequences(
        obs=obs,
        prev_action=prev_action,
        reward=reward,
        cont=torch.ones(e, t + 1),
        task=torch.as_tensor([task_index.get(name, 0) for name in ro.tasks]),
        tokens=torch.as_tensor(ro.token_ids),
    )


@torch.no_grad()
def posterior_blocks(
    model: WorldModel, data: Sequences, names: tuple[str, ...], kinds=WorldModel.FEATURE_KINDS, chunk: int = 64
) -> dict[str, dict[str, np.ndarray]]:
    """Each component's posterior block on every step of ``data``, per feature kind: ``{kind: {name: (E * T, d)}}``."""
    model.eval()
    out: dict[str, list[torch.Tensor]] = {kind: [] for kind in kinds}
    for i in range(0, len(data), chunk):
        sl = slice(i, i + chunk)
        is_first = torch.zeros(data.obs[sl].shape[:2])
        is_first[:, 0] = 1
        post, _ = model.observe(data.obs[sl], data.prev_action[sl], is_first, data.tokens[sl], sample=False)
        for kind in kinds:
            out[kind].append(model.component_features(post, kind))
    result = {}
    for kind, parts in out.items():
        feats = torch.cat(parts).reshape(-1, model.m, parts[0].shape[-1]).numpy()
        result[kind] = {name: feats[:, k] for k, name in enumerate(names)}
    return result


@torch.no_grad()
def imagined_blocks(model: WorldModel, data: Sequences, horizon: int, names: tuple[str, ...], kind: str) -> dict:
    """Blocks (features ``kind``) imagined from the first observation only: ``{name: (E, horizon, d)}``."""
    model.eval()
    e = len(data)
    is_first = torch.ones(e, 1)
    post, _ = model.observe(data.obs[:, :1], data.prev_action[:, :1], is_first, data.tokens, sample=False)
    start = type(post)(post.deter[:, -1], post.stoch[:, -1], post.logits[:, -1])
    prior = model.imagine(start, data.prev_action[:, 1 : horizon + 1], data.tokens, sample=False)
    feats = model.component_features(prior, kind).numpy()  # (E, H, m, d)
    return {name: feats[:, :, k] for k, name in enumerate(names)}


def identify(
    cfg: WM3CConfig, out: str, resume: bool = False, progress: bool = True, force: bool = False
) -> dict[str, Any]:
    """Train on CompSynth train tasks, then measure block and imagination R^2; write everything to ``out``."""
    from compenv import synthetic

    cfg = resolve_encoder(cfg, (1,))  # auto: the MLP
    if cfg.model.encoder != "mlp":
        raise ValueError(
            f"CompSynth observations are vectors: identify needs encoder auto or mlp, got {cfg.model.encoder!r}"
        )
    if cfg.offline.imagine_horizon > cfg.offline.episode_length:
        raise ValueError(
            f"imagine_horizon {cfg.offline.imagine_horizon} exceeds episode_length {cfg.offline.episode_length}"
        )
    seed_rngs(cfg.run.seed)
    run = create_run(out, cfg, resume, RESUMABLE_KEYS, force=force)
    split = compenv.load_split(SPLIT)
    family = compenv.get_family(split.family)
    train_tasks = [t.name for t in split.tasks("train")]
    task_index = {name: i for i, name in enumerate(train_tasks)}
    # what the model's shapes need, read from the env: its action count, observation shape, latent components
    process = {"process_seed": cfg.offline.process_seed, "process_config": dict(cfg.offline.process_config)}
    probe = compenv.make(train_tasks[0], **process)
    try:
        n_actions, obs_shape = int(probe.action_space.n), tuple(probe.observation_space.shape)
        names = tuple(probe.unwrapped.component_slices)
    finally:
        probe.close()
    off = cfg.offline
    train_ro = synthetic.rollouts(SPLIT, "train", off.episodes, off.episode_length, seed=cfg.run.seed, **process)
    eval_ro = synthetic.rollouts(
        SPLIT, "train", off.eval_episodes, off.episode_length, seed=cfg.run.seed + 10_000, **process
    )
    test_ro = synthetic.rollouts(
        SPLIT, "test", off.eval_episodes, off.episode_length, seed=cfg.run.seed + 20_000, **process
    )
    normalizer = observation_normalizer(train_ro.observations, cfg.offline.obs_normalize)
    save_observation_normalizer(run.path / NORMALIZER_FILE, cfg.offline.obs_normalize, normalizer)
    data = rollouts_to_sequences(train_ro, task_index, n_actions, normalizer)
    model = WorldModel(cfg, obs_shape, n_actions, len(train_tasks), family.nvec.tolist()).to(cfg.run.device)
    fit(model, data, cfg, run, resume=resume, progress=progress)

    eval_data = rollouts_to_sequences(eval_ro, task_index, n_actions, normalizer)
    test_data = rollouts_to_sequences(test_ro, task_index, n_actions, normalizer)
    true = eval_ro.blocks()
    kind = "factorized" if cfg.model.factorized else "unfactorized baseline"
    episodes = eval_ro.episode_ids()  # fit/eval sets and CV folds keep episodes whole
    est = posterior_blocks(model, eval_data, names)
    blocks = {
        features: compenv.block_r2(
            est[features],
            true,
            fit_size=cfg.offline.fit_size,
            eval_size=cfg.offline.eval_size,
            seed=cfg.run.seed,
            label=f"{kind}, train tasks, {features} features",
            groups=episodes,
        )
        for features in WorldModel.FEATURE_KINDS
    }
    block = blocks[cfg.offline.block_features]
    h = cfg.offline.imagine_horizon
    # probabilities of imagined priors are spread out where posterior ones are sharp: imagine with modes
    imagine_kind = "mode" if cfg.offline.block_features == "probs" else cfg.offline.block_features
    imagined = imagined_blocks(model, test_data, h, names, imagine_kind)
    imagined_true = {c: b[:, 1 : h + 1] for c, b in synthetic.latent_blocks(test_ro.latents).items()}
    imagination = compenv.imagination_r2(
        est[imagine_kind],
        true,
        imagined,
        imagined_true,
        fit_size=cfg.offline.fit_size,
        seed=cfg.run.seed,
        label=f"{kind}, unseen test tasks",
        fit_groups=episodes,
    )
    references = reference_scores(
        synthetic.get_process(process["process_seed"], process["process_config"]),
        eval_ro,
        test_ro,
        h,
        fit_size=cfg.offline.fit_size,
        eval_size=cfg.offline.eval_size,
        seed=cfg.run.seed,
    )
    block.save_json(run.path / "block_r2.json")
    block.plot(run.path / "block_r2.png")
    for features, result in blocks.items():
        if features != cfg.offline.block_features:
            result.save_json(run.path / f"block_r2_{features}.json")
            result.plot(run.path / f"block_r2_{features}.png")
    imagination.save_json(run.path / "imagination_r2.json")
    imagination.plot(run.path / "imagination_r2.png")
    loss_keys = (
        "loss/total",
        "loss/rep",
        "loss/obs",
        "loss/reward",
        "loss/trans",
        "loss/kl_dyn",
        "loss/mi",
        "loss/spar",
        "mine/max_mean",
        "mine/min_mean",
        "mask/obs_ratio",
        "mask/reward_ratio",
    )
    rows = run.metrics()
    plot_curves(rows, run.plots_dir / "losses.png", keys=loss_keys, smooth=5)
    summary = {
        "run": str(run.path),
        "factorized": cfg.model.factorized,
        "seed": cfg.run.seed,
        "process_seed": cfg.offline.process_seed,
        "process_config": dict(cfg.offline.process_config),
        "steps": int(model.step),
        "block_features": cfg.offline.block_features,
        "config": cfg.flat(),  # what `wm3c summarize` groups runs by
        "block_r2": block.matrix.tolist(),
        "diagonal": block.diagonal.tolist(),
        "diagonal_min": float(block.diagonal.min()),
        "off_diagonal_mean": block.off_diagonal_mean,
        "off_diagonal_max": block.off_diagonal_max,
        "imagination_features": imagine_kind,
        "imagination_r2_mean": imagination.mean.tolist(),
        "by_features": {
            features: {
                "block_r2": result.matrix.tolist(),
                "diagonal": result.diagonal.tolist(),
                "off_diagonal_mean": result.off_diagonal_mean,
            }
            for features, result in blocks.items()
        },
        "references": references,
        "target_met": bool(block.diagonal.min() >= 0.9 and block.off_diagonal_mean <= 0.2),
        "final_metrics": rows[-1] if rows else {},
    }
    curve = identification_curve(
        model, cfg, run.path, eval_data, names=names, true=true, episodes=episodes, final=block
    )
    if curve is not None:
        summary["curve"] = curve
    atomic_write_text(run.path / "identification.json", json.dumps(summary, indent=2) + "\n")
    return {"summary": summary, "block": block, "imagination": imagination}


def reference_scores(
    process, eval_ro, test_ro, horizon: int, *, fit_size: int, eval_size: int, seed: int
) -> dict[str, Any]:
    """What the scores are compared with, from the true process alone (no model):

    - ``true_vs_true``: block R^2 of the true components against themselves on the evaluation
      episodes: the off-diagonal that the process's own dependence between components gives (near 0
      when they barely interact, higher with ``cross_coupling``), the floor of any model's;
    - ``oracle_imagination``: imagination R^2 per step on the unseen tasks of the true model's
      noise-free rollout from the true start state under the episode's actions: the most any
      imagination can explain, the transition noise being unpredictable;
    - ``action_only_imagination``: the same rollout from the train latents' mean instead of the
      true start: what the tokens and actions explain without the start state.

    Both imaginations are scored like the model's (``compenv.imagination_r2``, regressors fitted
    on the evaluation episodes' true latents)."""
    from compenv import synthetic

    true = eval_ro.blocks()
    groups = eval_ro.episode_ids()
    self_r2 = compenv.block_r2(true, true, fit_size=fit_size, eval_size=eval_size, seed=seed, groups=groups)
    imagined_true = {c: b[:, 1 : horizon + 1] for c, b in synthetic.latent_blocks(test_ro.latents).items()}
    out: dict[str, Any] = {
        "true_vs_true": {"diagonal": self_r2.diagonal.tolist(), "off_diagonal_mean": self_r2.off_diagonal_mean}
    }
    mean_start = eval_ro.latents.reshape(-1, eval_ro.latents.shape[-1]).mean(0)
    for name, start in (
        ("oracle_imagination", test_ro.latents[:, 0]),
        ("action_only_imagination", np.broadcast_to(mean_start, test_ro.latents[:, 0].shape)),
    ):
        latents, steps = np.asarray(start, dtype=float), []
        for t in range(horizon):
            latents = process.transition_mean(latents, test_ro.actions[:, t], test_ro.token_ids)
            steps.append(latents)
        rolled = synthetic.latent_blocks(np.stack(steps, 1))
        result = compenv.imagination_r2(
            true, true, rolled, imagined_true, fit_size=fit_size, seed=seed, fit_groups=groups
        )
        out[name] = result.mean.tolist()
    return out


def identification_curve(
    model: WorldModel, cfg: WM3CConfig, run_dir: Path, data: Sequences, *, names, true, episodes, final
) -> dict[str, Any] | None:
    """Block R^2 (``block_features``) of every weight snapshot of the run (``offline.snapshot_every``) on
    the same held-out episodes, fit / eval samples and folds as the final score ``final`` (the result
    of the last update, added when no snapshot holds it): ``identification_curve.json`` and ``.png``.
    None for a run without snapshots."""
    paths = snapshots(run_dir)
    if not paths:
        return None
    kind = cfg.offline.block_features
    probe = copy.deepcopy(model)
    rows = []
    for path in paths:
        step = load_model(path, probe, cfg)
        est = posterior_blocks(probe, data, names, kinds=(kind,))[kind]
        result = compenv.block_r2(
            est,
            true,
            fit_size=cfg.offline.fit_size,
            eval_size=cfg.offline.eval_size,
            seed=cfg.run.seed,
            groups=episodes,
        )
        rows.append((step, result))
    if rows[-1][0] != int(model.step):
        rows.append((int(model.step), final))
    curve = {
        "block_features": kind,
        "steps": [step for step, _ in rows],
        "diagonal": [r.diagonal.tolist() for _, r in rows],
        "diagonal_mean": [float(np.mean(r.diagonal)) for _, r in rows],
        "off_diagonal_mean": [float(r.off_diagonal_mean) for _, r in rows],
    }
    atomic_write_text(run_dir / "identification_curve.json", json.dumps(curve, indent=2) + "\n")
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 3.5))
    diag = np.asarray(curve["diagonal"])
    for k, name in enumerate(names):
        ax.plot(curve["steps"], diag[:, k], lw=1, alpha=0.6, label=f"diagonal {name}")
    ax.plot(curve["steps"], curve["diagonal_mean"], color="k", lw=2, label="diagonal mean")
    ax.plot(curve["steps"], curve["off_diagonal_mean"], color="tab:red", lw=2, ls="--", label="off-diagonal mean")
    ax.set(
        xlabel="world-model updates",
        ylabel="block R^2",
        ylim=(-0.05, 1.05),
        title=f"identification over training ({kind})",
    )
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    write_png(fig, run_dir / "identification_curve.png")
    return curve
