"""WM3C's adaptation to one test task: a new task row, some parameters frozen, online training on the task.

See :mod:`agents.wm3c.agent` for what is trained and what is frozen. The adaptation schedule is
the paper's (hyperparameter table, "Adaptation"): the sparsity threshold ``adapt_sparsity_rate``
(0.35) and MINE's maximize and minimize terms on from the first update. There is no random
prefill: the trained policy collects from the first step, and updates start once one episode of
the task is in the (new, empty) replay, at the run's ``train_ratio``.
"""

from __future__ import annotations

import copy
from typing import Any

import gymnasium as gym
import numpy as np
import torch

import compenv
from agents.wm3c.acting import PrivateRNG, stream_seed
from agents.wm3c.loop import OnlineLoop
from agents.wm3c.replay import EpisodeReplay
from agents.wm3c.world_model import WorldModel

__all__ = ["ADAPTED_PREFIXES", "FROZEN_PREFIXES", "VIT_PREFIXES", "Adaptation", "novel_token_rows", "trainable_split"]

#: world-model parameters that dynamics-only adaptation trains: representation, transition, masks, task encoder
ADAPTED_PREFIXES = (
    "post_",
    "img_",
    "gru_",
    "prior_",
    "masks.",
    "task_embedding.",
    "task_map.",
    "token_embedding.",
)


#: the visual module, which dynamics-only adaptation always freezes (the paper, appendix "Adaptation
#: Details"): the MAE (encoder mae), whatever the prefixes above say
FROZEN_PREFIXES = ("mae.",)
#: the MAE variant's two small ViTs (its ``encoder.`` and ``obs_decoder.``): trained in dynamics-only
#: adaptation only with ``model.adapt_vit``, frozen with the visual module otherwise
VIT_PREFIXES = ("encoder.", "obs_decoder.")


def trainable_split(model: WorldModel, full: bool) -> tuple[list[str], list[str]]:
    """Names of the world model's parameters that adaptation trains and those it freezes."""
    names = [n for n, _ in model.named_parameters() if not n.startswith("mine.")]
    if full:
        return names, []
    adapted = ADAPTED_PREFIXES
    if model.cfg.model.encoder == "mae" and model.cfg.model.adapt_vit:
        adapted = (*adapted, *VIT_PREFIXES)
    trained = [n for n in names if n.startswith(adapted) and not n.startswith(FROZEN_PREFIXES)]
    return trained, [n for n in names if n not in trained]


def novel_token_rows(model, trained: list[str], task: compenv.TaskSpec) -> list[int]:
    """Rows of the token embedding for ``task``'s tokens that none of the ``trained`` tasks has."""
    seen = [set() for _ in range(model.m)]
    for name in trained:
        for i, tok in enumerate(compenv.get_task(name).token_ids):
            seen[i].add(int(tok))
    offsets = model.token_offsets.tolist()
    return [int(offsets[i] + tok) for i, tok in enumerate(task.token_ids) if int(tok) not in seen[i]]


class Adaptation:
    """The running adaptation of one agent's base model to ``task``."""

    def __init__(self, agent: Any, task: compenv.TaskSpec, full: bool = False):
        """``agent``: the :class:`agents.wm3c.agent.WM3CAgent` whose base model is adapted."""
        base_model, base_behavior, base_tasks = agent._base
        self.task, self.full = task, full
        cfg = agent.cfg.replace(
            sparsity_rate=agent.cfg.sparsity.adapt_sparsity_rate,
            mine_optimize_after=0,
            mine_maximize_after=0,
            mine_minimize_after=0,
        )
        self.cfg = cfg
        model = copy.deepcopy(base_model)
        behavior = copy.deepcopy(base_behavior)
        model.cfg, behavior.cfg = cfg, cfg
        tokens = torch.as_tensor(np.asarray(task.token_ids, dtype=np.int64))
        self.tasks = list(base_tasks)
        if task.name in self.tasks:
            row = self.tasks.index(task.name)
        elif cfg.use_task_embedding:
            row = model.add_task(tokens.to(model.step.device))
            self.tasks.append(task.name)
        else:
            row = -1  # no task table: nothing to add
        self.row = row
        trained, frozen = trainable_split(model, full)
        self.trained, self.frozen = trained, frozen
        trained_set = set(trained)
        for name, p in model.named_parameters():
            if not name.startswith("mine."):
                p.requires_grad_(name in trained_set)
        model.token_rows = None
        if cfg.use_tokens and not full:
            rows = novel_token_rows(model, base_tasks, task)
            mask = torch.zeros(model.token_embedding.num_embeddings, 1, device=model.step.device)
            mask[rows] = 1.0
            model.token_rows = mask
            model.token_embedding.weight.requires_grad_(bool(rows))
            self.novel_rows = rows
        else:
            self.novel_rows = []
        self.model, self.behavior = model, behavior
        self.replay = EpisodeReplay(cfg.run.replay_capacity)
        self.loop: OnlineLoop | None = None
        # the updates' random stream (latent samples, imagination, MINE's shuffles): its own, seeded from
        # the first adaptation env's seed, so that an adaptation repeats whatever the caller's torch
        # global state is, and leaves that state as it was
        self.rng: PrivateRNG | None = None
        self.env_steps = 0

    def run(self, env: gym.Env, steps: int) -> None:
        """``steps`` more env steps of adaptation on ``env`` (a fresh env of the task, already seeded)."""
        seed = int(env.unwrapped.np_random.integers(2**31 - 1))
        vec = gym.vector.SyncVectorEnv([lambda: env], autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
        tokens = np.asarray(self.task.token_ids, dtype=np.int64)[None]
        if self.rng is None:
            self.rng = PrivateRNG(stream_seed("adapt", self.task.name, seed), self.model.step.device)
        with self.rng:
            if self.loop is None:
                self.loop = OnlineLoop(
                    self.cfg,
                    self.model,
                    self.behavior,
                    self.replay,
                    vec,
                    task_ids=[self.row],
                    tokens=tokens,
                    seed=seed,
                    prefill=0,
                )
                self.loop.pretrain_mae = False  # the trained model's MAE: no MAE-only updates before adapting
            else:
                self.loop.vec = vec
            self.loop.start(seed)
            target = self.loop.state.env_steps + steps
            while self.loop.state.env_steps < target:
                self.loop.env_step()
                for _ in range(self.loop.due_updates()):
                    self.loop.update()
        self.env_steps = self.loop.state.env_steps

    def acting_parts(self):
        """Copies of the adapted model and behaviour, for acting while the adaptation goes on."""
        model, behavior = copy.deepcopy(self.model), copy.deepcopy(self.behavior)
        model.eval()
        return model, behavior
