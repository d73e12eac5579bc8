"""Planning with a WM3C world model at decision time: ``policy=plan``.

At each step the agent filters the observation into its posterior as always, then, instead of
reading the actor, imagines candidate action sequences of ``horizon`` steps from it through the
prior's modes and takes the first action of the best (the rest is replanned at the next step).
A sequence's score is the imagined return the behaviour learns from, cut at the horizon:

    G = sum_{k=1..H} w_k r_k + value * w_{H+1} V(s_H),    w_1 = 1,  w_{k+1} = w_k * discount * c_k

with ``r_k`` and ``c_k`` the reward and continuation heads at the ``k``-th imagined state, ``V``
the critic and ``discount`` the behaviour's (as :func:`agents.wm3c.returns.lambda_returns` with
``lambda = 1``).

- **Discrete actions**: every one of the ``n ** horizon`` sequences is scored (exact search),
  refused beyond ``max_sequences``.
- **Box actions**: MPPI as TD-MPC2 plans (nicklashansen/tdmpc2 e9f5932, tdmpc2/tdmpc2.py:138-202,
  its settings config.yaml:34-42): ``samples`` sequences of which ``policy_samples`` come from the
  actor and the rest from a per-step normal (mean warm-started from the previous step's plan
  shifted by one, std ``max_std``), ``iterations`` refits of that normal to the ``elites`` best,
  weighted by ``exp(temperature * (G - max G))``; the action is the first of one elite drawn by
  those weights (TD-MPC2's evaluation, without its exploration noise). Random draws come from the
  acting policy's stream, so a seeded evaluation repeats.

Planning trusts the world model beyond the actor: it is a test of what the model knows (on an
unseen composition, the model may transfer where the actor does not), at the cost of
``horizon x candidates`` imagined steps per env step.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import torch

from agents.common.config import require_at_least
from agents.wm3c.world_model import State

__all__ = ["PlanSettings", "Planner", "sequence_returns", "tree_returns"]


@dataclass(frozen=True)
class PlanSettings:
    """How ``policy=plan`` searches; the Box defaults are TD-MPC2's (config.yaml:34-42)."""

    horizon: int = 4
    value: bool = True  # add the critic's value of the last imagined state
    tasks: str = "all"  # plan on every task, or on "unseen" ones only (no row of the task table)
    max_sequences: int = 4096  # discrete: refuse an exhaustive search larger than this
    samples: int = 512
    iterations: int = 6
    elites: int = 64
    policy_samples: int = 24
    temperature: float = 0.5
    min_std: float = 0.05
    max_std: float = 2.0

    def __post_init__(self) -> None:
        require_at_least(self, 1, ("horizon", "max_sequences", "samples", "iterations", "elites"), prefix="plan_")
        if not 0 <= self.policy_samples < self.samples:
            raise ValueError(
                f"plan_policy_samples must be in [0, plan_samples={self.samples}), got {self.policy_samples}"
            )
        if self.elites > self.samples:
            raise ValueError(f"plan_elites must be <= plan_samples={self.samples}, got {self.elites}")
        if not 0 < self.min_std <= self.max_std:
            raise ValueError(f"plan needs 0 < plan_min_std <= plan_max_std, got {self.min_std} and {self.max_std}")
        if self.tasks not in ("all", "unseen"):
            raise ValueError(f"plan_tasks must be 'all' or 'unseen', got {self.tasks!r}")
        if self.temperature <= 0:
            raise ValueError(f"plan_temperature must be > 0, got {self.temperature}")

    @classmethod
    def from_options(cls, options: dict[str, str]) -> PlanSettings:
        """Settings from ``{name: text}`` (the ``plan_<name>=<value>`` options of an agent spec)."""
        fields = {f.name: f for f in dataclasses.fields(cls)}
        values: dict[str, Any] = {}
        for name, text in options.items():
            if name not in fields:
                raise ValueError(f"unknown plan setting {name!r}; allowed: {', '.join('plan_' + f for f in fields)}")
            kind = type(getattr(cls, name))
            if kind is bool:
                if text.lower() not in ("true", "false", "1", "0", "on", "off"):
                    raise ValueError(f"plan_{name} must be true or false, got {text!r}")
                values[name] = text.lower() in ("true", "1", "on")
            elif kind is str:
                values[name] = text
            else:
                try:
                    values[name] = kind(text)
                except ValueError:
                    raise ValueError(
                        f"plan_{name} must be a{'n int' if kind is int else ' number'}, got {text!r}"
                    ) from None
        return cls(**values)

    def check(self, action_dim: int, discrete: bool) -> None:
        """Refuse an exhaustive search over more than ``max_sequences`` sequences."""
        count = action_dim**self.horizon
        if discrete and count > self.max_sequences:
            raise ValueError(
                f"plan_horizon={self.horizon} with {action_dim} actions searches {count} sequences, "
                f"more than plan_max_sequences={self.max_sequences}: lower the horizon or raise the limit"
            )

    def describe(self, discrete: bool) -> str:
        """The settings that shape the plan for this kind of action space, as ``key=value, ...``."""
        box = ("samples", "iterations", "elites", "policy_samples", "temperature", "min_std", "max_std")
        keys = ("horizon", "value", "tasks", *(() if discrete else box))
        return ", ".join(f"{k}={str(getattr(self, k)).lower()}" for k in keys)


def sequence_returns(
    model: Any,
    behavior: Any,
    start: State,
    task: torch.Tensor,
    tokens: torch.Tensor,
    actions: torch.Tensor,
    *,
    value: bool,
) -> torch.Tensor:
    """``(N,)``: the score ``G`` (module docstring) of each of ``N`` action sequences ``actions (H, N, A)``
    (as the world model reads them: one-hot or in [-1, 1]) from the states ``start`` (batch ``N``)."""
    ctx, z = _conditioning(model, task, tokens)
    discount = float(behavior.cfg.behavior.discount)
    state, weight = start, torch.ones(len(task), device=actions.device)
    total = torch.zeros(len(task), device=actions.device)
    for step in range(actions.shape[0]):
        state, reward, cont, last = _advance(model, state, actions[step], ctx, task=task, tokens=tokens, z=z)
        total = total + weight * reward
        weight = weight * discount * cont
    if value:
        total = total + weight * behavior.critic.mean(behavior.critic(last))
    return total


def tree_returns(
    model: Any, behavior: Any, start: State, task: torch.Tensor, tokens: torch.Tensor, horizon: int, *, value: bool
) -> torch.Tensor:
    """``(N, n ** horizon)``: the score ``G`` of every sequence of ``horizon`` discrete actions (of the
    model's ``n``) from each of the ``N`` states ``start``, in :func:`itertools.product` order.

    The same numbers as :func:`sequence_returns` over every sequence, with each shared prefix imagined
    once (``n + n^2 + ... + n^H`` steps instead of ``H n^H``)."""
    n_act, n = model.action_dim, len(task)
    discount = float(behavior.cfg.behavior.discount)
    eye = torch.eye(n_act, device=start.deter.device)
    state, weight, total = start, torch.ones(n, device=eye.device), torch.zeros(n, device=eye.device)
    for _ in range(horizon):  # each node's children are rows node * n_act + a (product order)
        state, weight, total = _repeat(state, n_act), weight.repeat_interleave(n_act), total.repeat_interleave(n_act)
        task, tokens = task.repeat_interleave(n_act), tokens.repeat_interleave(n_act, 0)
        ctx, z = _conditioning(model, task, tokens)
        state, reward, cont, last = _advance(
            model, state, eye.repeat(len(task) // n_act, 1), ctx, task=task, tokens=tokens, z=z
        )
        total = total + weight * reward
        weight = weight * discount * cont
    if value:
        total = total + weight * behavior.critic.mean(behavior.critic(last))
    return total.reshape(n, n_act**horizon)


def _conditioning(model: Any, task: torch.Tensor, tokens: torch.Tensor) -> tuple[dict[str, Any], Any]:
    """The transition's token context and the task vector ``z`` (None without task embeddings) of a batch."""
    return model.context(tokens, len(task)), (model.task_vector(task, tokens) if model.cfg.use_task_embedding else None)


def _advance(model: Any, state: State, action: torch.Tensor, ctx: dict[str, Any], *, task, tokens, z):
    """One imagined step through the prior's mode: the next state, its reward and continuation, and
    its reward features (what the critic reads)."""
    state = model.img_step(state, action, ctx, sample=False)
    heads, _ = model.features(state, task, tokens, heads=("reward", "cont"), z=z, penalties=False)
    reward = model.reward_head.mean(model.reward_head(heads["reward"]))
    return state, reward, torch.sigmoid(model.cont_head(heads["cont"])), heads["reward"]


def _repeat(state: State, times: int) -> State:
    return State(*(torch.repeat_interleave(getattr(state, f), times, 0) for f in ("deter", "stoch", "logits")))


class Planner:
    """The search of ``n`` environments acted on together (the Box plan's warm start is per env)."""

    def __init__(self, settings: PlanSettings, model: Any, behavior: Any, n: int):
        self.settings, self.model, self.behavior, self.n = settings, model, behavior, int(n)
        actor = behavior.actor
        self.discrete, self.action_dim = actor.discrete, actor.action_dim
        dev = model.step.device
        settings.check(self.action_dim, self.discrete)
        if not self.discrete:
            self.prev_mean = torch.zeros(self.n, settings.horizon, self.action_dim, device=dev)

    def act(self, post: State, task: torch.Tensor, tokens: torch.Tensor, first: torch.Tensor) -> torch.Tensor:
        """The planned actions from the posteriors ``post`` (batch ``n``): ids ``(n,)`` or ``(n, A)``;
        ``first (n,)`` marks envs whose episode starts (their warm start is dropped)."""
        if self.discrete:
            return self._exhaustive(post, task, tokens)
        return self._mppi(post, task, tokens, first)

    def _exhaustive(self, post: State, task: torch.Tensor, tokens: torch.Tensor) -> torch.Tensor:
        h = self.settings.horizon
        scores = tree_returns(self.model, self.behavior, post, task, tokens, h, value=self.settings.value)
        return scores.argmax(1) // self.action_dim ** (h - 1)  # product order: the first action leads

    def initial_mean(self, first: torch.Tensor) -> torch.Tensor:
        """``(n, H, A)``: where each env's search starts, its previous plan shifted by one step (the
        last step zero), or zero for an env whose episode starts (tdmpc2.py:165-167)."""
        mean = torch.zeros_like(self.prev_mean)
        mean[:, :-1] = self.prev_mean[:, 1:] * (1.0 - first).reshape(-1, 1, 1)
        return mean

    def _mppi(self, post: State, task: torch.Tensor, tokens: torch.Tensor, first: torch.Tensor) -> torch.Tensor:
        cfg, n, a_dim = self.settings, self.n, self.action_dim
        h, s, p, e = cfg.horizon, cfg.samples, cfg.policy_samples, cfg.elites
        model, actor = self.model, self.behavior.actor
        start = _repeat(post, s)
        task_s, tokens_s = torch.repeat_interleave(task, s), torch.repeat_interleave(tokens, s, 0)
        actions = torch.empty(h, n, s, a_dim, device=post.deter.device)
        if p:  # the actor's own sequences through the prior's modes (tdmpc2.py:153-159)
            state = _repeat(post, p)
            task_p, tokens_p = torch.repeat_interleave(task, p), torch.repeat_interleave(tokens, p, 0)
            ctx = model.context(tokens_p, len(task_p))
            for step in range(h):
                feat, _ = model.features(state, task_p, tokens_p, heads=("reward",), penalties=False)
                act = actor.act(feat["reward"])
                actions[step, :, :p] = act.reshape(n, p, a_dim)
                if step + 1 < h:
                    state = model.img_step(state, actor.encode(act), ctx, sample=False)
        mean = self.initial_mean(first)
        std = torch.full_like(mean, cfg.max_std)
        rows = torch.arange(n, device=mean.device)[:, None]
        for _ in range(cfg.iterations):
            noise = torch.randn(n, s - p, h, a_dim, device=mean.device)
            drawn = (mean[:, None] + std[:, None] * noise).clamp(-1.0, 1.0)  # (n, s-p, h, A)
            actions[:, :, p:] = drawn.permute(2, 0, 1, 3)
            returns = (
                sequence_returns(
                    model, self.behavior, start, task_s, tokens_s, actions.reshape(h, n * s, a_dim), value=cfg.value
                )
                .reshape(n, s)
                .nan_to_num(0.0)
            )
            elite_value, idx = torch.topk(returns, e, dim=1)  # (n, e)
            elite = actions.permute(1, 2, 0, 3)[rows, idx]  # (n, e, h, A)
            score = torch.exp(cfg.temperature * (elite_value - elite_value.max(1, keepdim=True).values))
            score = score / score.sum(1, keepdim=True)
            mean = (score[..., None, None] * elite).sum(1)
            std = (score[..., None, None] * (elite - mean[:, None]) ** 2).sum(1).sqrt().clamp(cfg.min_std, cfg.max_std)
        pick = torch.multinomial(score, 1)[:, 0]  # one elite per env, by its weight (tdmpc2.py:195-197)
        self.prev_mean = mean
        return elite[torch.arange(n, device=mean.device), pick, 0].clamp(-1.0, 1.0)
