"""WM3C's behaviour: DreamerV3's actor-critic, learned in imagination from replayed posterior states.

What the actor and critic read is the paper's compact state (section "Compact states for policy
learning"): the reward-masked deterministic part ``m_r * h``, the stochastic part and the task
embedding ``z``, i.e. the reward head's input (:meth:`WorldModel.features`); with ``masks`` off it
is the full state. One behaviour update (:meth:`Behavior.update`):

1. start from every replayed posterior state of the world model's batch (detached);
2. imagine ``horizon`` steps with the actor sampling actions and the prior transition. With
   ``actor_grad: reinforce`` (the default; DreamerV3's published recipe for discrete and
   continuous actions alike) this runs without gradients; with ``actor_grad: dynamics`` (Dreamer
   v1's, the 2023 DreamerV3 release's for continuous actions, and the default of the
   NM512/dreamerv3-torch port for DMC; ``auto`` picks it for Box actions) the actions are
   reparameterized samples and the actor's gradient flows back through the world model's
   transition, reward head and the critic (the world model and critic are not changed by it);
3. rewards and continuation flags from the world model's heads, values from the critic, and
   lambda-returns (:func:`lambda_returns`) weighted by the cumulative discounted continuation;
4. critic: two-hot symexp cross-entropy towards the returns, plus a regularizer towards the slow
   (EMA) critic's predictions; actor: ``-log pi(a) * sg((R - v) / max(1, S))`` (``reinforce``) or
   ``-R / sg(max(1, S))`` (``dynamics``) minus the entropy bonus, with ``S`` the EMA of the 95th
   minus the 5th return percentile.

The actor is a bounded normal for ``Box`` actions (mean ``tanh``, std in ``[min_std, max_std]``;
actions are clipped to [-1, 1] when acting) and a categorical with 1% unimix for ``Discrete``.
"""

from __future__ import annotations

import copy
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from agents.wm3c.compiled import compiled, host_scalars
from agents.wm3c.config import ConfigError, WM3CConfig
from agents.wm3c.networks import TwoHotHead, mlp
from agents.wm3c.returns import AdvantageNormalizer, ReturnNormalizer, lambda_returns
from agents.wm3c.world_model import State, WorldModel

__all__ = ["Actor", "Behavior"]


class Actor(nn.Module):
    """The policy head: a bounded normal (``discrete=False``) or a categorical with unimix."""

    def __init__(self, in_dim: int, action_dim: int, discrete: bool, cfg: WM3CConfig):
        super().__init__()
        self.discrete, self.action_dim = discrete, action_dim
        own = cfg.behavior
        self.min_std, self.max_std, self.unimix = own.actor_min_std, own.actor_max_std, cfg.model.unimix
        out = action_dim if discrete else 2 * action_dim
        self.net = mlp(in_dim, cfg.behavior.actor_units, cfg.behavior.actor_layers, out)

    def dist(self, feat: torch.Tensor) -> torch.distributions.Distribution:
        raw = self.net(feat)
        if self.discrete:
            probs = raw.softmax(-1)
            probs = (1 - self.unimix) * probs + self.unimix / self.action_dim
            return torch.distributions.Categorical(probs=probs, validate_args=False)
        mean, std = raw.chunk(2, -1)
        std = (self.max_std - self.min_std) * torch.sigmoid(std + 2.0) + self.min_std
        # no argument validation: its checks are host synchronisations (and graph breaks when compiled)
        normal = torch.distributions.Normal(torch.tanh(mean), std, validate_args=False)
        return torch.distributions.Independent(normal, 1, validate_args=False)

    def encode(self, sample: torch.Tensor) -> torch.Tensor:
        """The action as the world model reads it: one-hot for discrete, clipped to [-1, 1] otherwise."""
        if self.discrete:
            return F.one_hot(sample.long(), self.action_dim).float()
        return sample.float().clamp(-1.0, 1.0)

    def bound(self, sample: torch.Tensor, how: str = "clamp") -> torch.Tensor:
        """An imagined action as the transition reads it: :meth:`encode`, or for Box actions with
        ``how="rescale"`` ``a * sg(1 / max(1, |a|))``, the same value as the clamp with a nonzero
        gradient beyond [-1, 1] (dreamerv3 8fa35f8 nets.py:106-108)."""
        if self.discrete or how == "clamp":
            return self.encode(sample)
        if how != "rescale":
            raise ValueError(f"unknown action bound {how!r}; allowed: clamp, rescale")
        sample = sample.float()
        return sample * (1.0 / torch.clamp(sample.abs(), min=1.0)).detach()

    def act(self, feat: torch.Tensor, deterministic: bool = False) -> torch.Tensor:
        """A sampled (or the most likely) action: class ids ``(B,)`` or vectors ``(B, A)`` in [-1, 1]."""
        dist = self.dist(feat)
        if deterministic:
            sample = dist.probs.argmax(-1) if self.discrete else dist.mean
        else:
            sample = dist.sample()
        return sample if self.discrete else sample.clamp(-1.0, 1.0)


class Behavior(nn.Module):
    """Actor, critic, slow critic and return normalizer, on the world model's reward features."""

    def __init__(self, cfg: WM3CConfig, model: WorldModel, discrete: bool):
        super().__init__()
        self.cfg = cfg
        self.feat_dim = model.feature_dim
        #: run the imagined step through torch.compile (:func:`agents.wm3c.compiled.setup_compile` sets it)
        self.compiled: bool | str = False
        #: the actor's gradient, ``reinforce`` or ``dynamics`` (``actor_grad: auto`` picks by the action space)
        self.actor_grad = cfg.behavior.actor_grad
        if self.actor_grad == "auto":
            self.actor_grad = "reinforce" if discrete else "dynamics"
        if discrete and self.actor_grad == "dynamics":
            raise ConfigError(
                "behavior.actor_grad='dynamics' needs continuous (Box) actions; this action space is "
                "Discrete: use actor_grad='reinforce'"
            )
        self.actor = Actor(self.feat_dim, model.action_dim, discrete, cfg)
        self.critic = TwoHotHead(
            self.feat_dim, cfg.behavior.actor_units, cfg.behavior.actor_layers, cfg.model.reward_bins
        )
        self.slow_critic = copy.deepcopy(self.critic).requires_grad_(False)
        slots = model.n_tasks + 1 if cfg.behavior.return_norm == "per_task" else None
        self.returns = ReturnNormalizer(cfg.behavior.return_norm_decay, slots=slots)
        if cfg.behavior.advantage_norm == "meanstd":  # only then: older checkpoints have no such buffers
            self.advantages = AdvantageNormalizer()

    @property
    def grad_clip(self) -> float:
        """The gradient-norm clip of actor and critic (``behavior_grad_clip``, else ``optim.grad_clip``)."""
        own = self.cfg.behavior.behavior_grad_clip
        return self.cfg.optim.grad_clip if own is None else own

    def make_optimizers(self) -> dict[str, torch.optim.Optimizer]:
        own = self.cfg.behavior.behavior_eps
        eps = self.cfg.optim.eps if own is None else own  # dreamerv3 8fa35f8 configs.yaml:80-81 (1e-5)
        return {
            "actor": torch.optim.Adam(self.actor.parameters(), lr=self.cfg.behavior.actor_lr, eps=eps),
            "critic": torch.optim.Adam(self.critic.parameters(), lr=self.cfg.behavior.critic_lr, eps=eps),
        }

    @staticmethod
    def policy_features(model: WorldModel, state: State, task: torch.Tensor, token_ids: torch.Tensor, z=None):
        """What actor and critic read: the reward head's input (``m_r * h``, stochastic part, ``z``)."""
        feats, _ = model.features(state, task, token_ids, heads=("reward",), z=z, penalties=False)
        return feats["reward"]

    def imagine(self, model: WorldModel, start: State, task: torch.Tensor, token_ids: torch.Tensor, grad: bool = False):
        """``horizon`` imagined steps from ``start`` (flat batch): features ``(H+1, N, F)``, actions ``(H, N, ...)``,
        and the predicted rewards and continuation probabilities ``(H+1, N)`` (index 0 unused).

        ``grad``: keep the graph, with reparameterized actions, so that the actor's loss can
        backpropagate through the imagined trajectory (``actor_grad: dynamics``)."""
        with torch.set_grad_enabled(grad):
            return self._imagine(model, start, task, token_ids, grad)

    def imagine_step(
        self,
        model: WorldModel,
        state: State,
        ctx: dict[str, Any],
        *,
        task: torch.Tensor,
        token_ids: torch.Tensor,
        z: torch.Tensor | None,
        grad: bool,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, State]:
        """One imagined step from ``state``: its policy (reward) and continuation features, the actor's
        sampled action and the prior state it leads to; the body of :meth:`imagine`'s loop (compiled
        with ``--compile``: a fixed graph, no host synchronisation)."""
        heads, _ = model.features(state, task, token_ids, heads=("reward", "cont"), z=z, penalties=False)
        # actor(sg(s)) with actor_detach_input (dreamerv3 8fa35f8 agent.py:267)
        dist = self.actor.dist(heads["reward"].detach() if self.cfg.behavior.actor_detach_input else heads["reward"])
        sample = dist.rsample() if grad else dist.sample()
        action = self.actor.bound(sample, self.cfg.behavior.action_bound)
        return heads["reward"], heads["cont"], sample, model.img_step(state, action, ctx)

    def _imagine(self, model: WorldModel, start: State, task: torch.Tensor, token_ids: torch.Tensor, grad: bool):
        ctx = model.context(token_ids, start.deter.shape[0])
        z = model.task_vector(task, token_ids) if self.cfg.use_task_embedding else None  # fixed along the rollout
        step = compiled(Behavior.imagine_step, self.compiled)
        state, feats, conts, actions = start, [], [], []
        for _ in range(self.cfg.behavior.horizon):
            feat, cont_feat, sample, state = step(
                self, model, state, ctx, task=task, token_ids=token_ids, z=z, grad=grad
            )
            feats.append(feat)
            conts.append(cont_feat)
            actions.append(sample)
        heads, _ = model.features(state, task, token_ids, heads=("reward", "cont"), z=z, penalties=False)
        feats.append(heads["reward"])
        conts.append(heads["cont"])
        feat = torch.stack(feats, 0)
        reward = model.reward_head.mean(model.reward_head(feat))
        cont = torch.sigmoid(model.cont_head(torch.stack(conts, 0)))
        return feat, torch.stack(actions, 0), reward, cont

    def update(
        self,
        model: WorldModel,
        post: State,
        batch: dict[str, torch.Tensor],
        optimizers: dict[str, torch.optim.Optimizer],
    ) -> dict[str, float]:
        """One actor-critic update from the world model's posterior states ``post (B, T, ...)`` of ``batch``."""
        cfg = self.cfg
        b, t_len = post.deter.shape[:2]
        flat = State(*(getattr(post, f).detach().flatten(0, 1) for f in ("deter", "stoch", "logits")))
        task = batch["task"].long().repeat_interleave(t_len)
        tokens = batch["tokens"].long().repeat_interleave(t_len, 0)
        cont0 = batch["cont"].reshape(-1).float()
        subset = bool(cfg.behavior.imag_starts) and cfg.behavior.imag_starts < b * t_len
        if subset and cfg.behavior.critic_replay > 0:
            raise ConfigError(
                f"behavior.critic_replay needs imagination from all {b * t_len} replayed states "
                f"(behavior.imag_starts=0), got imag_starts={cfg.behavior.imag_starts}"
            )
        if subset:  # a random subset of the start states
            pick = torch.randperm(b * t_len, device=task.device)[: cfg.behavior.imag_starts]
            flat = State(flat.deter[pick], flat.stoch[pick], flat.logits[pick])
            task, tokens, cont0 = task[pick], tokens[pick], cont0[pick]
        dynamics = self.actor_grad == "dynamics"
        was_training = model.training
        model.eval()
        feats, actions, reward, cont = self.imagine(model, flat, task, tokens, grad=dynamics)
        model.train(was_training)
        # the start state is real: its continuation is the replayed one
        cont = torch.cat([cont0.unsqueeze(0), cont[1:].detach()], 0)
        targets = compiled(Behavior.targets, self.compiled)(self, feats, reward, cont, dynamics=dynamics)
        with torch.no_grad():
            value, ret = targets[1].detach(), targets[2].detach()
            scale = self.returns.update(ret, task)  # a scalar, or per start state (return_norm: per_task)
            adv = (ret - value[:-1]) / scale
            if cfg.behavior.advantage_norm == "meanstd":
                adv = self.advantages(adv)
        replayed = (batch["reward"].float(), batch["cont"].float()) if cfg.behavior.critic_replay > 0 else None
        losses = compiled(Behavior.losses, self.compiled)
        actor_loss, critic_loss, entropy = losses(
            self, feats, actions, targets, adv, scale, replayed=replayed, dynamics=dynamics
        )
        metrics: dict[str, Any] = {}
        modules = {"actor": self.actor, "critic": self.critic}
        for name in modules:
            optimizers[name].zero_grad(set_to_none=True)
        # one backward for both: the actor's loss reaches no critic parameter (targets) and the critic's
        # no actor parameter; nothing else (the world model) accumulates
        params = [p for module in modules.values() for p in module.parameters()]
        torch.autograd.backward([actor_loss, critic_loss], inputs=params)
        for name, module in modules.items():
            metrics[f"grad/{name}_norm"] = nn.utils.clip_grad_norm_(module.parameters(), self.grad_clip)
            optimizers[name].step()
        with torch.no_grad():  # the slow critic follows the critic
            for slow_p, p in zip(self.slow_critic.parameters(), self.critic.parameters(), strict=True):
                slow_p.mul_(cfg.behavior.critic_ema).add_((1 - cfg.behavior.critic_ema) * p)
        metrics.update(
            {
                "behavior/actor_loss": actor_loss.detach(),
                "behavior/critic_loss": critic_loss.detach(),
                "behavior/entropy": entropy.detach(),
                "behavior/return": ret.mean().detach(),
                "behavior/value": value.mean().detach(),
                "behavior/imag_reward": reward[1:].mean().detach(),
                "behavior/return_scale": scale.mean(),
            }
        )
        return host_scalars(metrics)

    def targets(
        self, feats: torch.Tensor, reward: torch.Tensor, cont: torch.Tensor, *, dynamics: bool
    ) -> tuple[torch.Tensor, ...]:
        """From an imagined trajectory (``feats (H+1, N, F)``, ``reward`` and ``cont (H+1, N)``): the
        critic's logits of its states, their lambda-returns (carrying the actor's gradient with
        ``dynamics``), the slow critic's values and each step's weight (the cumulative discounted
        continuation). Compiled with ``--compile``: a fixed graph, no host synchronisation.

        The critic's logits are of detached states; with ``reinforce`` their mean is the value, with
        ``dynamics`` the value is the critic's on the states themselves with its parameters detached:
        the actor's gradient passes through the critic but never into it."""
        cfg = self.cfg.behavior
        critic_logits = self.critic(feats.detach())
        if dynamics:
            frozen = {name: p.detach() for name, p in self.critic.named_parameters()}
            value = self.critic.mean(torch.func.functional_call(self.critic, frozen, (feats,)))
        else:
            with torch.no_grad():
                value = self.critic.mean(critic_logits)
        with torch.set_grad_enabled(dynamics):  # the returns carry the actor's gradient only with dynamics
            ret = lambda_returns(reward, value, cont, cfg.discount, cfg.return_lambda)
        with torch.no_grad():
            slow = self.slow_critic.mean(self.slow_critic(feats))
            weight = torch.cumprod(torch.cat([torch.ones_like(cont[:1]), cfg.discount * cont[1:-1]], 0), 0)
        return critic_logits, value, ret, slow, weight

    def losses(
        self,
        feats: torch.Tensor,
        actions: torch.Tensor,
        targets: tuple[torch.Tensor, ...],
        adv: torch.Tensor,
        scale: torch.Tensor,
        *,
        replayed: tuple[torch.Tensor, torch.Tensor] | None,
        dynamics: bool,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The actor's loss, the critic's loss and the actor's mean entropy, from the imagined ``feats``
        and ``actions``, :meth:`targets`' outputs, the normalized advantages ``adv`` and the return
        scale; ``replayed``: the batch's rewards and continuations ``(B, T)`` for the critic's loss on
        the replayed sequences (``critic_replay``). Compiled with ``--compile``."""
        cfg = self.cfg.behavior
        critic_logits, _, ret, slow, weight = targets
        target = ret.detach()
        # critic: returns and the slow critic's predictions as two-hot targets
        logits = critic_logits[:-1]
        critic_loss = self.critic.loss(logits, target, (cfg.critic_slow_reg, slow[:-1]))
        critic_loss = (critic_loss * weight).mean()
        if replayed is not None:
            replay_loss = self._replay_critic_loss(critic_logits[0], target[0], slow[0], *replayed)
            critic_loss = critic_loss + cfg.critic_replay * replay_loss
        # actor: REINFORCE with normalized advantages, or the normalized return backpropagated through
        # the imagined dynamics; plus an entropy bonus
        dist = self.actor.dist(feats[:-1].detach())
        entropy = dist.entropy()
        objective = ret / scale if dynamics else dist.log_prob(actions.detach()) * adv  # agent.py:293-298
        actor_loss = (-(objective + cfg.actor_entropy * entropy) * weight).mean()
        return actor_loss, critic_loss, entropy.mean()

    def _replay_critic_loss(
        self, logits: torch.Tensor, boot: torch.Tensor, slow: torch.Tensor, reward: torch.Tensor, cont: torch.Tensor
    ) -> torch.Tensor:
        """The critic's loss on the replayed sequences (DreamerV3's ``repval``, dreamerv3 e3f0224
        agent.py:449-475): lambda-returns of the replayed rewards and continuations, bootstrapped at
        each step from the imagined return started there (``boot``), and the slow-critic regularizer.

        ``logits (B*T, bins)`` (the critic's, of the replayed states), ``boot`` and ``slow (B*T,)`` are
        of the replayed states in batch order; ``reward`` and ``cont (B, T)`` the batch's."""
        cfg = self.cfg.behavior
        b, t = reward.shape
        seq = lambda x: x.reshape(b, t, *x.shape[1:]).transpose(0, 1)  # noqa: E731  (T, B, ...)
        reward, cont = reward.transpose(0, 1), cont.transpose(0, 1)
        with torch.no_grad():
            target = lambda_returns(reward, seq(boot), cont, cfg.discount, cfg.return_lambda)  # (T-1, B)
        logits = seq(logits)[:-1]
        loss = self.critic.loss(logits, target, (cfg.critic_slow_reg, seq(slow)[:-1]))
        return loss.mean()
