"""The WM3C world model: a factorized DreamerV3 RSSM with token-conditioned components.

Latent ``s_t = (c_1,t, ..., c_m,t)``: component ``i`` has its own deterministic state ``h_i,t``
(a LayerNorm GRU) and its own ``stoch`` categorical variables of ``classes`` classes (1% unimix).
Every per-component network is a *grouped* layer (:mod:`agents.wm3c.networks`), so the ``m``
components run as one batched op:

- transition model ``p(c_i,t | e_i, s_{t-1}, a_{t-1})``: ``h_i,t = GRU_i(h_i,t-1, Dense_i([z_{t-1},
  a_{t-1}, e_i]))`` with ``z_{t-1}`` the stochastic parts of *all* components, then prior logits
  from ``h_i,t``;
- representation model ``q(c_i,t | x_t, e_i, s_{t-1}, a_{t-1})``: posterior logits from
  ``[h_i,t, x_t, e_i]``, ``x_t`` the observation embedding (the paper's ``h_t``);
- component-wise KL: ``sum_i KL(q_i || p_i)`` with DreamerV3's balancing (``kl_dyn`` on the prior,
  ``kl_rep`` on the posterior) and free bits applied per component (``free_bits / m`` each, so
  the total allowance equals the baseline's);
- decoders (observation, two-hot reward, Bernoulli continuation) read ``[m_o * h, z, task z]``,
  where the masks act on the deterministic part ``h = (h_1, ..., h_m)`` only;
- MINE constraints (:mod:`agents.wm3c.mine`) on each component's posterior: its class
  probabilities, or (``mine_features``) the straight-through one-hot sample (``sample``), or the
  deterministic state followed by that sample (``state``).

``factorized: false`` is the DreamerV3-like baseline: one component of ``m * deter`` units and
``m * stoch`` variables, no token embeddings, no task embedding, no MI terms (masks follow
their own switch). With ``baseline_tokens: true`` it keeps the token embeddings (its one latent
reads all ``m`` of them) and the task embedding: a baseline that differs from WM3C only in
factorization.

**Task embedding** ``z``: a table row per trained task; a task without a row (id -1) gets the
zero-shot rule, a small map from its token embeddings to ``z`` trained beside the table
(:meth:`WorldModel.task_vector`); adaptation adds a row started from that map (:meth:`add_task`).

**Estimated blocks** (:meth:`WorldModel.component_features`): block ``i`` is the posterior (or,
when imagining, prior) class probabilities of component ``i``'s ``stoch`` variables, ``stoch *
classes`` features, or the one-hot most likely class of each variable, or the component's
deterministic state followed by those one-hots. For the baseline, the ``m * deter`` units and the
``m * stoch`` variables of its one latent are cut into ``m`` equal contiguous slices each, the
paper's comparison.

Over 400 lines, for a reason: one ``nn.Module``, whose recurrent steps, heads and objective read the
same parameters and whose step functions the compiled update calls as methods; its parts live in
their own modules (:mod:`~agents.wm3c.networks`, :mod:`~agents.wm3c.mae`, :mod:`~agents.wm3c.mine`,
:mod:`~agents.wm3c.masks`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from agents.wm3c.compiled import compiled, host_scalars
from agents.wm3c.config import WM3CConfig, resolve_encoder
from agents.wm3c.mae import FeatureDecoder, FeatureEncoder, MaskedAutoencoder
from agents.wm3c.masks import GatedMask, cosine_schedule, sparsity_penalty
from agents.wm3c.mine import MINEGroup, build_inputs, mi_objective, token_onehot
from agents.wm3c.networks import (
    BernoulliHead,
    GroupLayerNorm,
    GroupLinear,
    ImageDecoder,
    ImageEncoder,
    TwoHotHead,
    VectorDecoder,
    VectorEncoder,
    mlp,
)

__all__ = ["State", "WorldModel", "categorical_kl"]


@dataclass
class State:
    """RSSM state, batched: ``deter (..., G, D)``, ``stoch`` one-hot samples and ``logits`` ``(..., G, S, K)``."""

    deter: torch.Tensor
    stoch: torch.Tensor
    logits: torch.Tensor

    def probs(self) -> torch.Tensor:
        return self.logits.softmax(-1)

    @staticmethod
    def stack(states: list[State], dim: int = 1) -> State:
        """States of one time step each, stacked along ``dim`` (time)."""
        return State(*(torch.stack([getattr(s, f) for s in states], dim) for f in ("deter", "stoch", "logits")))


def categorical_kl(lhs_logits: torch.Tensor, rhs_logits: torch.Tensor) -> torch.Tensor:
    """``KL(lhs || rhs)`` of independent categoricals ``(..., G, S, K)``, summed over ``S``: ``(..., G)``."""
    lp, rp = lhs_logits.log_softmax(-1), rhs_logits.log_softmax(-1)
    return (lp.exp() * (lp - rp)).sum(-1).sum(-1)


class WorldModel(nn.Module):
    """WM3C's world model for observations of ``obs_shape`` and ``action_dim``-dim actions.

    Args:
        cfg: the config (sizes per component, switches, loss scales).
        obs_shape: ``(d,)`` for vectors (MLP encoder) or ``(H, W, C)`` images (CNN).
        action_dim: size of the (one-hot or continuous) action vector.
        n_tasks: number of tasks (rows of the task embedding).
        token_vocab: vocabulary size of each language component (``m`` entries).
    """

    def __init__(self, cfg: WM3CConfig, obs_shape: tuple[int, ...], action_dim: int, n_tasks: int, token_vocab):
        super().__init__()
        cfg = resolve_encoder(cfg, obs_shape)  # encoder auto: from the observations' shape
        self.cfg = cfg
        self.obs_shape, self.action_dim, self.n_tasks = tuple(obs_shape), int(action_dim), int(n_tasks)
        self.token_vocab = [int(v) for v in token_vocab]
        self.m = m = len(self.token_vocab)
        if m < 1:
            raise ValueError("token_vocab needs at least one language component")
        self.groups = g = m if cfg.model.factorized else 1
        self.deter_dim = cfg.model.deter if cfg.model.factorized else m * cfg.model.deter
        self.stoch_dim = cfg.model.stoch if cfg.model.factorized else m * cfg.model.stoch
        k, s, d, h = cfg.model.classes, self.stoch_dim, self.deter_dim, cfg.model.hidden
        # token input of each group: its own token's embedding, or all m of them for the one-latent baseline
        tok = (cfg.model.token_dim if cfg.model.factorized else m * cfg.model.token_dim) if cfg.use_tokens else 0
        # encoders / decoders
        if cfg.model.encoder == "mlp":
            if len(self.obs_shape) != 1:
                raise ValueError(f"the mlp encoder needs vector observations, got shape {self.obs_shape}")
            self.encoder: nn.Module = VectorEncoder(
                self.obs_shape[0], cfg.model.units, cfg.model.layers, cfg.model.symlog_obs
            )
        else:
            if len(self.obs_shape) != 3 or self.obs_shape[:2] != (cfg.model.image_size,) * 2:
                size = cfg.model.image_size
                raise ValueError(f"the {cfg.model.encoder} encoder needs ({size}, {size}, C) images, got {obs_shape}")
            if cfg.model.encoder == "mae":
                mc = cfg.model
                # the visual module, trained by its own loss and optimizer (:meth:`make_optimizers`)
                self.mae = MaskedAutoencoder(
                    mc.image_size,
                    self.obs_shape[-1],
                    patch=mc.mae_patch,
                    dim=mc.mae_dim,
                    depth=mc.mae_depth,
                    heads=mc.mae_heads,
                    decoder_dim=mc.mae_decoder_dim,
                    decoder_depth=mc.mae_decoder_depth,
                    decoder_heads=mc.mae_decoder_heads,
                    mask_ratio=mc.mae_mask_ratio,
                    early_conv=mc.mae_early_conv,
                    reward=mc.mae_reward,
                    loss_patches=mc.mae_loss_patches,
                    pixel_norm=mc.mae_pixel_norm,
                )
                # the dynamics module's small ViT on the MAE's features (the table's image size = the grid)
                self.encoder = FeatureEncoder(mc.mae_dim, self.mae.grid, mc.vit_dim, mc.vit_depth, mc.vit_heads)
            else:
                self.encoder = ImageEncoder(cfg.model.image_size, cfg.model.cnn_depth, self.obs_shape[-1])
        embed = self.encoder.out_dim
        # language and task conditioning
        if cfg.use_tokens:
            self.token_embedding = nn.Embedding(sum(self.token_vocab), cfg.model.token_dim)
            offsets = torch.tensor([0] + self.token_vocab[:-1]).cumsum(0)
            self.register_buffer("token_offsets", offsets, persistent=False)
        if cfg.use_task_embedding:
            self.task_embedding = nn.Embedding(self.n_tasks, cfg.model.task_dim)
        #: what an unknown task (id -1) gets as z: "map" (of its tokens) or "mean" (of the table's rows)
        self.zero_shot = "map"
        #: adaptation: a (rows, 1) 0/1 mask of the token embedding rows that updates may change (None: all)
        self.token_rows: torch.Tensor | None = None
        # RSSM, one group per component. Inputs shared by every component (z_{t-1}, a_{t-1}, x_t) go
        # through one dense layer of G * hidden outputs; per-component weights are grouped layers.
        if cfg.model.transition_inputs == "all":
            self.img_shared = nn.Linear(g * s * k + self.action_dim, g * h, bias=False)
        else:  # each component reads its own z_{i,t-1} (grouped) and the action (shared)
            self.img_own = GroupLinear(g, s * k, h, bias=False)
            self.img_shared = nn.Linear(self.action_dim, g * h, bias=False)
        self.img_token = GroupLinear(g, tok, h, bias=False) if tok else None
        self.img_norm = GroupLayerNorm(g, h)
        self.gru_linear = GroupLinear(g, h + d, 3 * d)
        self.gru_norm = GroupLayerNorm(g, 3 * d)
        self.prior_hidden = GroupLinear(g, d, h)
        self.prior_norm = GroupLayerNorm(g, h)
        self.prior_out = GroupLinear(g, h, s * k)
        self.post_embed = nn.Linear(embed, g * h, bias=False)
        self.post_deter = GroupLinear(g, d, h, bias=False)
        self.post_token = GroupLinear(g, tok, h, bias=False) if tok and cfg.model.posterior_tokens else None
        self.post_norm = GroupLayerNorm(g, h)
        self.post_out = GroupLinear(g, h, s * k)
        # decoders on [masked deter, stoch, task]
        feat = self.feature_dim
        if cfg.model.encoder == "mlp":
            self.obs_decoder: nn.Module = VectorDecoder(
                feat, self.obs_shape[0], cfg.model.units, cfg.model.layers, cfg.model.symlog_obs
            )
        elif cfg.model.encoder == "mae":  # predicts the MAE's features of the frame
            mc = cfg.model
            self.obs_decoder = FeatureDecoder(
                feat, mc.mae_dim, self.mae.grid, mc.vit_dim, mc.vit_decoder_depth, mc.vit_heads
            )
        else:
            self.obs_decoder = ImageDecoder(feat, cfg.model.image_size, cfg.model.cnn_depth, self.obs_shape[-1])
        self.reward_head = TwoHotHead(feat, cfg.model.units, cfg.model.layers, cfg.model.reward_bins)
        self.cont_head = BernoulliHead(feat, cfg.model.units, cfg.model.layers)
        if cfg.sparsity.masks:
            gate = cfg.sparsity.gate_init
            self.masks = nn.ModuleDict({name: GatedMask(g * d, gate) for name in ("obs", "reward", "cont")})
        if cfg.use_mi:
            vmax = max(self.token_vocab)
            comp = s * k + (d if cfg.mine.mine_features == "state" else 0)
            past = g * comp + self.action_dim if cfg.mine.mine_past else 0
            x_mask = shared_mask = None
            if cfg.mine.mine_max_input == "stoch":  # the max estimators (group i * m + i) skip every h
                x_mask = torch.ones(m * m, comp + vmax)
                shared_mask = torch.ones(m * m, past)
                for i in range(m):
                    x_mask[i * m + i, :d] = 0.0  # c_i is [h_i, one-hots]
                    if cfg.mine.mine_past:
                        for j in range(g):  # s_{t-1} is [c_0, ..., c_{m-1}, a_{t-1}]
                            shared_mask[i * m + i, j * comp : j * comp + d] = 0.0
            self.mine = MINEGroup(
                m * m,
                vmax,
                comp + vmax,
                past,
                cfg.mine.mine_hidden,
                ma_rate=cfg.mine.mine_ma_rate,
                x_mask=x_mask,
                shared_mask=shared_mask,
            )
        if cfg.use_task_embedding:
            # the zero-shot rule for a task without a row: a map from its token embeddings to z,
            # regressed onto the table's rows during training (beyond the paper, which adapts only).
            # Initialized from its own generator so that every other tensor starts as it did without it.
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(int(torch.initial_seed()) % (2**31) + 7)
                self.task_map = mlp(m * cfg.model.token_dim, cfg.model.units, 1, cfg.model.task_dim)
        if cfg.model.initial_state == "learned":  # h_0 = tanh(w), w trained with the world model
            self.initial_deter = nn.Parameter(torch.zeros(g, d))  # dreamerv3 8fa35f8 nets.py:47
        self.register_buffer("step", torch.zeros((), dtype=torch.long))
        #: run the recurrent steps through torch.compile (:func:`agents.wm3c.compiled.setup_compile` sets it)
        self.compiled = False

    @property
    def feature_dim(self) -> int:
        """Width of the decoders' and the policy's features: ``[h, z_stoch, task z]`` (:meth:`features`)."""
        width = self.groups * self.deter_dim + self.groups * self.stoch_dim * self.cfg.model.classes
        return width + (self.cfg.model.task_dim if self.cfg.use_task_embedding else 0)

    # ------------------------------------------------------------------ parameter groups
    def world_model_parameters(self) -> list[nn.Parameter]:
        """Everything the world-model optimizer trains (all but the MINE estimators and the MAE)."""
        own = {id(p) for name in ("mine", "mae") if hasattr(self, name) for p in getattr(self, name).parameters()}
        return [p for p in self.parameters() if id(p) not in own]

    def mae_parameters(self) -> list[nn.Parameter]:
        """The MAE's parameters that its own optimizer trains (none without encoder mae, or when frozen)."""
        return [p for p in self.mae.parameters() if p.requires_grad] if hasattr(self, "mae") else []

    def make_optimizers(self) -> dict[str, torch.optim.Optimizer]:
        """Adam for the world model (its parameters that require gradients) and, with MI on, a second
        Adam for the estimators.

        With ``sparsity.gate_lr`` set, the masks' ``b_gate`` are a second parameter group of the model's
        Adam at that learning rate (:mod:`agents.wm3c.masks`: the gates must move by about ``|h|``
        within the sparsity warmup); ``None`` keeps the one group of older runs (their optimizer
        states load)."""
        params = [p for p in self.world_model_parameters() if p.requires_grad]
        gate_lr = self.cfg.sparsity.gate_lr
        gates = {id(m.b_gate) for m in self.masks.values()} if gate_lr is not None and hasattr(self, "masks") else set()
        groups: list[dict[str, Any]] = [{"params": [p for p in params if id(p) not in gates]}]
        if any(id(p) in gates for p in params):
            groups.append({"params": [p for p in params if id(p) in gates], "lr": gate_lr})
        opts = {"model": torch.optim.Adam(groups, lr=self.cfg.optim.lr, eps=self.cfg.optim.eps)}
        if hasattr(self, "mine"):
            opts["mine"] = torch.optim.Adam(self.mine.parameters(), lr=self.cfg.mine.mine_lr, eps=self.cfg.optim.eps)
        if self.mae_parameters():  # MWM's decoupled MAE optimizer (agent.py:115-116: AdamW, its own lr)
            o = self.cfg.optim
            opts["mae"] = torch.optim.AdamW(
                self.mae_parameters(), lr=o.mae_lr, eps=o.eps, weight_decay=o.mae_weight_decay
            )
        return opts

    # ------------------------------------------------------------------ RSSM
    def initial(self, batch: int) -> State:
        """The state a sequence starts from: zeros, or (``initial_state: learned``) ``h_0 = tanh(w)`` and
        the prior's most likely codes at ``h_0`` (straight-through), as DreamerV3 (nets.py:45-49 at 8fa35f8)."""
        g, s, k, d = self.groups, self.stoch_dim, self.cfg.model.classes, self.deter_dim
        dev = self.step.device
        if self.cfg.model.initial_state == "zeros":
            return State(
                torch.zeros(batch, g, d, device=dev),
                torch.zeros(batch, g, s, k, device=dev),
                torch.zeros(batch, g, s, k, device=dev),
            )
        deter = torch.tanh(self.initial_deter)[None]  # (1, G, D)
        hidden = self._norm_silu(self.prior_norm, self.prior_hidden(deter))
        logits = self._logits(self.prior_out(hidden))
        stoch = self._sample(logits, sample=False)
        return State(deter.expand(batch, g, d), stoch.expand(batch, g, s, k), logits.expand(batch, g, s, k))

    def reset_state(self, state: State, first: torch.Tensor) -> State:
        """``state`` with the rows where ``first (B,)`` is 1 replaced by :meth:`initial` (zeros or learned)."""
        b = first.shape[0]
        keep = (1.0 - first.float()).reshape(b, 1, 1)
        masked = State(state.deter * keep, state.stoch * keep.unsqueeze(-1), state.logits)
        if self.cfg.model.initial_state == "zeros":
            return masked
        init, new = self.initial(b), (1.0 - keep)
        return State(
            masked.deter + new * init.deter,
            masked.stoch + new.unsqueeze(-1) * init.stoch,
            state.logits * keep.unsqueeze(-1) + new.unsqueeze(-1) * init.logits,
        )

    def tokens(self, token_ids: torch.Tensor) -> torch.Tensor | None:
        """Token embeddings ``e_i``: ``(B, m)`` ids to ``(B, m, token_dim)`` (None for the baseline)."""
        if not self.cfg.use_tokens:
            return None
        return self.token_embedding(token_ids.long() + self.token_offsets)

    def _logits(self, raw: torch.Tensor) -> torch.Tensor:
        shape = (*raw.shape[:-1], self.stoch_dim, self.cfg.model.classes)
        if self.cfg.model.unimix <= 0:  # log_softmax: log(softmax) underflows to -inf, and the KL to NaN
            return raw.reshape(shape).log_softmax(-1)
        probs = raw.reshape(shape).softmax(-1)
        probs = (1 - self.cfg.model.unimix) * probs + self.cfg.model.unimix / self.cfg.model.classes
        return torch.log(probs)

    @staticmethod
    def _sample(logits: torch.Tensor, sample: bool = True) -> torch.Tensor:
        probs = logits.softmax(-1)
        if sample:
            # inverse-CDF sampling: the distribution of torch.multinomial at 7-10x less CPU time for
            # these many small categoricals (benchmarks/README.md, "Sampling the categorical latents")
            cdf = probs.detach().cumsum(-1)
            u = torch.rand((*probs.shape[:-1], 1), device=probs.device, dtype=probs.dtype)
            index = (cdf <= u).sum(-1).clamp_(max=probs.shape[-1] - 1)  # the first class whose cdf exceeds u
        else:
            index = probs.argmax(-1)
        onehot = F.one_hot(index, probs.shape[-1]).to(probs.dtype)
        return onehot + probs - probs.detach()  # straight-through gradients

    def context(self, token_ids: torch.Tensor | None, batch: int) -> dict[str, Any]:
        """What stays fixed along a sequence: block-diagonal weights and the token terms ``e_i``."""
        g, h = self.groups, self.cfg.model.hidden
        ctx: dict[str, Any] = {
            "gru": self.gru_linear.block(),
            "prior_hidden": self.prior_hidden.block(),
            "prior_out": self.prior_out.block(),
            "post_deter": self.post_deter.block(),
            "post_out": self.post_out.block(),
            "img_tok": 0.0,
            "post_tok": 0.0,
        }
        if self.cfg.model.transition_inputs == "own":
            ctx["img_own"] = self.img_own.block()
        tokens = self.tokens(token_ids) if token_ids is not None else None
        if tokens is not None:
            tokens = tokens.reshape(batch, g, -1)  # the one-latent baseline reads all m embeddings
            ctx["img_tok"] = self.img_token(tokens).reshape(batch, g * h)
            if self.post_token is not None:
                ctx["post_tok"] = self.post_token(tokens).reshape(batch, g * h)
        return ctx

    def _norm_silu(self, norm: GroupLayerNorm, x: torch.Tensor) -> torch.Tensor:
        b = x.shape[0]
        return F.silu(norm(x.reshape(b, self.groups, -1)))

    def img_step(self, prev: State, prev_action: torch.Tensor, ctx: dict[str, Any], sample: bool = True) -> State:
        """Transition: the prior state at ``t`` from ``s_{t-1}`` and ``a_{t-1}`` (and ``e_i`` via ``ctx``)."""
        b, g, d = prev_action.shape[0], self.groups, self.deter_dim
        if "img_own" in ctx:
            own = self.img_own.flat(prev.stoch.reshape(b, -1), ctx["img_own"])
            x = self.img_shared(prev_action) + own + ctx["img_tok"]
        else:
            x = self.img_shared(torch.cat([prev.stoch.reshape(b, -1), prev_action], -1)) + ctx["img_tok"]
        x = self._norm_silu(self.img_norm, x)  # (B, G, H)
        parts = self.gru_norm(
            self.gru_linear.flat(torch.cat([x, prev.deter], -1).reshape(b, -1), ctx["gru"]).reshape(b, g, 3 * d)
        )
        reset, cand, update = parts.chunk(3, -1)
        cand = torch.tanh(torch.sigmoid(reset) * cand)
        update = torch.sigmoid(update - 1.0)
        deter = update * cand + (1.0 - update) * prev.deter
        hidden = self._norm_silu(self.prior_norm, self.prior_hidden.flat(deter.reshape(b, -1), ctx["prior_hidden"]))
        logits = self._logits(self.prior_out.flat(hidden.reshape(b, -1), ctx["prior_out"]).reshape(b, g, -1))
        return State(deter, self._sample(logits, sample), logits)

    def obs_step(self, prior: State, embed_proj: torch.Tensor, ctx: dict[str, Any], sample: bool = True) -> State:
        """Representation: the posterior at ``t`` from the prior's ``h_t`` and the projected observation embedding."""
        b, g = embed_proj.shape[0], self.groups
        x = self.post_deter.flat(prior.deter.reshape(b, -1), ctx["post_deter"]) + embed_proj + ctx["post_tok"]
        hidden = self._norm_silu(self.post_norm, x)
        logits = self._logits(self.post_out.flat(hidden.reshape(b, -1), ctx["post_out"]).reshape(b, g, -1))
        return State(prior.deter, self._sample(logits, sample), logits)

    def visual_features(self, obs: torch.Tensor) -> torch.Tensor:
        """What the world model reads of observations ``(..., *obs_shape)`` and its observation decoder
        predicts: the observations themselves, or (encoder mae) the MAE's features of the unmasked
        frames, detached (MWM agent.py:155-162: the world model's loss never reaches the MAE)."""
        if not hasattr(self, "mae"):
            return obs
        with torch.no_grad():
            return self.mae.features(obs)

    def embed(self, obs: torch.Tensor) -> torch.Tensor:
        """The observation embedding ``x_t`` of observations ``(..., *obs_shape)``."""
        return self.encoder(self.visual_features(obs))

    def observe(
        self,
        obs,
        prev_action,
        is_first,
        token_ids,
        *,
        state: State | None = None,
        sample: bool = True,
        embed: torch.Tensor | None = None,
    ):
        """Posterior and prior states over a sequence: ``obs (B, T, ...)``, ``prev_action (B, T, A)``.

        ``embed``: the observations' embedding (:meth:`embed`) when already computed."""
        b, t_len = prev_action.shape[:2]
        embed_proj = self.post_embed(self.embed(obs) if embed is None else embed)
        ctx = self.context(token_ids, b)
        state = state if state is not None else self.initial(b)
        step = compiled(WorldModel.observe_step, self.compiled)
        is_first = is_first.float()
        posts, priors = [], []
        for t in range(t_len):
            state, prior = step(self, state, prev_action[:, t], is_first[:, t], embed_proj[:, t], ctx, sample)
            posts.append(state)
            priors.append(prior)
        return State.stack(posts), State.stack(priors)

    def observe_step(
        self,
        prev: State,
        prev_action: torch.Tensor,
        is_first: torch.Tensor,
        embed_proj: torch.Tensor,
        ctx: dict[str, Any],
        sample: bool = True,
    ) -> tuple[State, State]:
        """One filtering step, ``(posterior, prior)`` at ``t``: where ``is_first (B,)`` is 1 an episode
        starts (the previous state is :meth:`reset_state`'s, the previous action zero), then the
        transition and the representation.

        The one step of :meth:`observe` and of acting (:class:`agents.wm3c.acting.PolicyState`);
        ``embed_proj``: the observation embedding through ``post_embed``."""
        b = prev_action.shape[0]
        prev = self.reset_state(prev, is_first)
        prior = self.img_step(prev, prev_action * (1.0 - is_first.float()).reshape(b, 1), ctx, sample)
        return self.obs_step(prior, embed_proj, ctx, sample), prior

    def imagine(self, start: State, actions: torch.Tensor, token_ids, sample: bool = True) -> State:
        """Prior rollout from ``start`` under ``actions (B, H, A)`` without observations: ``H`` states."""
        ctx = self.context(token_ids, actions.shape[0])
        state, out = start, []
        for t in range(actions.shape[1]):
            state = self.img_step(state, actions[:, t], ctx, sample)
            out.append(state)
        return State.stack(out)

    # ------------------------------------------------------------------ task embedding
    def task_from_tokens(self, token_ids: torch.Tensor) -> torch.Tensor:
        """The zero-shot task embedding of tasks ``(B, m)`` from their (detached) token embeddings."""
        return self.task_map(self.tokens(token_ids).detach().flatten(-2))

    def task_vector(self, task: torch.Tensor, token_ids: torch.Tensor | None = None) -> torch.Tensor:
        """``z`` of tasks ``(B,)``: the table's row, or for id -1 (a task without a row) the zero-shot rule."""
        idx = task.long()
        z = self.task_embedding(idx.clamp(min=0))
        unknown = idx < 0
        # no branch on the ids' values (a host synchronisation, and a graph break when compiled): the
        # zero-shot guess is computed for every task and kept where the id is -1
        if self.zero_shot == "mean":
            guess = self.task_embedding.weight.mean(0).expand_as(z)
        elif token_ids is not None:
            guess = self.task_from_tokens(token_ids)
        elif bool(unknown.any()):  # only without token ids: then an unknown task is an error
            raise ValueError("a task without a row of the task table (id -1) needs its token ids")
        else:
            return z
        return torch.where(unknown.unsqueeze(-1), guess, z)

    def add_task(self, token_ids: torch.Tensor) -> int:
        """A new row of the task table for a task of tokens ``(m,)``, started from the zero-shot rule; its id."""
        old = self.task_embedding
        with torch.no_grad():
            start = self.task_vector(torch.tensor([-1], device=old.weight.device), token_ids.reshape(1, -1).long())
            # from the rows themselves: no random init (it would draw from the caller's torch stream)
            table = nn.Embedding.from_pretrained(torch.cat([old.weight, start], 0), freeze=False)
        self.task_embedding = table
        self.n_tasks += 1
        return self.n_tasks - 1

    # ------------------------------------------------------------------ decoding
    def features(
        self,
        state: State,
        task: torch.Tensor | None,
        token_ids: torch.Tensor | None = None,
        heads: tuple[str, ...] = ("obs", "reward", "cont"),
        z: torch.Tensor | None = None,
        penalties: bool = True,
    ) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
        """Decoder inputs per head (``obs``, ``reward``, ``cont``) and the masks' L1 terms and ratios.

        The ``reward`` features (reward-masked deterministic part, stochastic part, ``z``) are also
        what the actor and critic read. ``z``: the task embeddings ``(B, task_dim)`` when already
        known (imagination computes them once per rollout); ``penalties=False`` skips the masks'
        L1 terms and ratios (nothing to train on).
        """
        lead = state.deter.shape[:-2]
        deter = state.deter.reshape(*lead, -1)
        rest = [state.stoch.reshape(*lead, -1)]
        if self.cfg.use_task_embedding:
            z = self.task_vector(task, token_ids) if z is None else z
            rest.append(z.reshape(z.shape[0], *([1] * (len(lead) - 1)), -1).expand(*lead, -1))
        feats, mask_info = {}, {}
        for name in heads:
            if self.cfg.sparsity.masks and not penalties:
                masked = self.masks[name].apply(deter)
            elif self.cfg.sparsity.masks:
                masked, l1, ratio = self.masks[name](deter)
                mask_info[name] = (l1, ratio)
            else:
                masked = deter
            feats[name] = torch.cat([masked, *rest], -1)
        return feats, mask_info

    def decode(self, state: State, task: torch.Tensor | None, token_ids=None) -> dict[str, torch.Tensor]:
        """Predicted observation (decoded), reward mean and continuation probability."""
        feats, _ = self.features(state, task, token_ids)
        pred = self.obs_decoder(feats["obs"])
        return {
            "obs": self.mae.render(pred) if hasattr(self, "mae") else self.obs_decoder.decode(pred),
            "reward": self.reward_head.mean(self.reward_head(feats["reward"])),
            "cont": torch.sigmoid(self.cont_head(feats["cont"])),
        }

    #: what :meth:`component_features` can read out of a state as each component's block
    FEATURE_KINDS = ("state", "mode", "probs")

    def component_features(self, state: State, kind: str = "probs") -> torch.Tensor:
        """Estimated blocks ``(..., m, d)``, one per language component (see the module doc).

        ``kind``: ``"probs"``, the class probabilities of the component's ``stoch`` variables;
        ``"mode"``, the one-hot most likely class of each (the discrete code without sampling
        noise); ``"state"``, the component's deterministic state followed by that mode. For the
        baseline, its one latent is cut into ``m`` equal contiguous slices of each part.
        """
        if kind not in self.FEATURE_KINDS:
            raise ValueError(f"unknown component feature kind {kind!r}; allowed: {', '.join(self.FEATURE_KINDS)}")
        probs = state.probs()
        lead = probs.shape[:-3]
        if kind != "probs":
            probs = F.one_hot(probs.argmax(-1), probs.shape[-1]).to(probs.dtype)
        feats = probs.reshape(*lead, self.m, -1)
        if kind == "state":
            feats = torch.cat([state.deter.reshape(*lead, self.m, -1), feats], -1)
        return feats

    # ------------------------------------------------------------------ losses
    def schedules(self, step: int) -> dict[str, float]:
        """The scheduled quantities at ``step``: sparsity threshold, MI coefficient and switches."""
        cfg = self.cfg
        out = {"threshold": cosine_schedule(step, cfg.sparsity.sparsity_warmup, 0.0, cfg.sparsity.sparsity_rate)}
        maximize = cfg.use_mi and step >= cfg.mine.mine_maximize_after
        minimize = cfg.use_mi and step >= cfg.mine.mine_minimize_after
        start = min(cfg.mine.mine_maximize_after, cfg.mine.mine_minimize_after)
        out["mi_coef"] = (
            cosine_schedule(step - start, cfg.mine.mi_anneal_steps, 0.0, cfg.loss.mi_scale) if cfg.use_mi else 0.0
        )
        out["maximize"], out["minimize"] = float(maximize), float(minimize)
        out["optimize_mine"] = float(cfg.use_mi and step >= cfg.mine.mine_optimize_after)
        return out

    def head_losses(
        self,
        feats: dict[str, torch.Tensor],
        target: torch.Tensor,
        reward: torch.Tensor,
        cont: torch.Tensor,
        post_logits: torch.Tensor,
        prior_logits: torch.Tensor,
    ) -> tuple[torch.Tensor, ...]:
        """The decoder's and heads' losses on a sequence's features (:meth:`features`) and its
        posterior's and prior's KL terms: ``(obs, reward, cont, kl_dyn (B, T, G), dyn, rep, entropy)``,
        each a mean over the batch but ``kl_dyn``, the dynamics KL per component before free bits.
        Compiled with ``--compile``: a fixed graph, no host synchronisation."""
        cfg = self.cfg
        obs_loss = self.obs_decoder.loss(self.obs_decoder(feats["obs"]), target).mean()
        reward_loss = self.reward_head.loss(self.reward_head(feats["reward"]), reward).mean()
        cont_loss = self.cont_head.loss(self.cont_head(feats["cont"]), cont).mean()
        # component-wise KL (B, T, G), balanced, free bits per component
        kl_dyn = categorical_kl(post_logits.detach(), prior_logits)
        kl_rep = categorical_kl(post_logits, prior_logits.detach())
        free = cfg.loss.free_bits / self.groups
        dyn = torch.clamp(kl_dyn, min=free).sum(-1).mean()
        rep = torch.clamp(kl_rep, min=free).sum(-1).mean()
        # nats per step; a State's logits are already normalized log-probabilities (``_logits``)
        entropy = -(post_logits.exp() * post_logits).sum((-1, -2, -3)).mean()
        return obs_loss, reward_loss, cont_loss, kl_dyn, dyn, rep, entropy

    def loss(self, batch: dict[str, torch.Tensor], step: int | None = None):
        """The total loss and every term, at ``step`` (default: the model's own update count).

        ``extras`` also holds the posterior states (``post``, with gradients) for the behaviour.

        ``batch``: ``obs (B, T, ...)``, ``prev_action (B, T, A)`` (``a_{t-1}``, zero at a first step),
        ``reward (B, T)`` (received on arriving at ``o_t``), ``cont (B, T)``, ``is_first (B, T)``,
        ``task (B,)``, ``tokens (B, m)``.
        Returns ``(total, metrics, extras)``; ``extras["mine_inputs"]`` holds the detached
        estimator inputs when MI is on.
        """
        cfg = self.cfg
        step = int(self.step) if step is None else int(step)
        sched = self.schedules(step)
        target = self.visual_features(batch["obs"])  # the observations, or the MAE's (detached) features
        embed = self.encoder(target)
        post, prior = self.observe(batch["obs"], batch["prev_action"], batch["is_first"], batch["tokens"], embed=embed)
        feats, mask_info = self.features(post, batch["task"], batch["tokens"])
        head_losses = compiled(WorldModel.head_losses, self.compiled)
        obs_loss, reward_loss, cont_loss, kl_dyn, dyn, rep, entropy = head_losses(
            self, feats, target, batch["reward"], batch["cont"], post.logits, prior.logits
        )
        l_rep = obs_loss + reward_loss + cont_loss
        l_trans = cfg.loss.kl_dyn * dyn + cfg.loss.kl_rep * rep
        metrics: dict[str, Any] = {  # tensors until host_scalars: one synchronisation
            "loss/obs": obs_loss.detach(),
            "loss/reward": reward_loss.detach(),
            "loss/cont": cont_loss.detach(),
            "loss/rep": l_rep.detach(),
            "loss/trans": l_trans.detach(),
            "loss/kl_dyn": dyn.detach(),
            "loss/kl_rep": rep.detach(),
            "post/entropy": entropy.detach(),
        }
        for i, value in enumerate(kl_dyn.detach().mean((0, 1)).unbind()):
            metrics[f"kl/component{i}"] = value
        # sparsity
        l_spar = torch.zeros((), device=l_rep.device)
        for name, (l1, ratio) in mask_info.items():
            l_spar = l_spar + sparsity_penalty(l1, ratio, sched["threshold"])
            metrics[f"mask/{name}_ratio"] = torch.as_tensor(ratio).detach()
            metrics[f"mask/{name}_l1"] = l1.detach()
            metrics[f"mask/{name}_gate"] = self.masks[name].b_gate.mean().detach()  # mean b_gate
        metrics["mask/threshold"] = sched["threshold"]
        metrics["loss/spar"] = l_spar.detach()
        # mutual information
        l_mi = torch.zeros((), device=l_rep.device)
        extras: dict[str, Any] = {"post": post, "prior": prior}
        if cfg.use_mi:
            b, t_len = batch["prev_action"].shape[:2]
            if cfg.mine.mine_features in ("sample", "state"):
                comp = post.stoch.reshape(b, t_len, self.m, -1)  # straight-through one-hot samples
                if cfg.mine.mine_features == "state":
                    comp = torch.cat([post.deter.reshape(b, t_len, self.m, -1), comp], -1)
            else:
                comp = self.component_features(post)  # (B, T, m, S*K), with gradients
            prev = torch.cat([torch.zeros_like(comp[:, :1]), comp[:, :-1]], 1).detach()  # s_{t-1}, stop-gradient
            prev = prev * (1.0 - batch["is_first"].float()).reshape(b, t_len, 1, 1)
            if not cfg.mine.mine_past:
                prev = prev[..., :0]
            onehot = token_onehot(batch["tokens"], max(self.token_vocab)).unsqueeze(1).expand(b, t_len, self.m, -1)
            # samples whose s_{t-1} is known: not the first step of a batch sequence, unless it starts an episode
            known = batch["is_first"].reshape(b, t_len).bool().clone()
            known[:, 1:] = True
            if not cfg.mine.mine_past:
                known[:] = True  # no s_{t-1} in the conditioning: every step serves
            candidates = known.reshape(-1).nonzero().squeeze(1)
            n = min(candidates.numel(), cfg.mine.mine_samples)
            pick = candidates[torch.randperm(candidates.numel(), device=comp.device)[:n]]  # a random subset
            perm = torch.randperm(n, device=comp.device)
            label, x, shared = build_inputs(
                onehot.reshape(b * t_len, self.m, -1)[pick],
                comp.reshape(b * t_len, self.m, -1)[pick],
                prev.reshape(b * t_len, -1)[pick],
                batch["prev_action"].reshape(b * t_len, -1)[pick],
            )
            extras["mine_inputs"] = (label, x.detach(), shared.detach(), perm)
            if sched["maximize"] or sched["minimize"]:
                bounds = self.mine.frozen_bound(label, x, shared, perm)
                l_mi, sums = mi_objective(bounds, self.m, bool(sched["maximize"]), bool(sched["minimize"]))
                metrics["mi/max_sum"], metrics["mi/min_sum"] = sums.detach().unbind()
            metrics["mi/coef"] = sched["mi_coef"]
        metrics["loss/mi"] = l_mi.detach()
        total = cfg.loss.rep_scale * l_rep + cfg.loss.trans_scale * l_trans + sched["mi_coef"] * l_mi
        if cfg.use_task_embedding and cfg.loss.task_map_scale:  # the zero-shot map regresses onto the table's rows
            known = batch["task"].long() >= 0
            target = self.task_embedding(batch["task"].long().clamp(min=0)).detach()
            err = ((self.task_from_tokens(batch["tokens"]) - target) ** 2).sum(-1)
            map_loss = (err * known).sum() / known.sum().clamp(min=1)
            metrics["loss/task_map"] = map_loss.detach()
            total = total + cfg.loss.task_map_scale * map_loss
        total = total + cfg.loss.sparsity_scale * l_spar
        if cfg.loss.post_entropy:
            total = total + cfg.loss.post_entropy * entropy
        metrics["loss/total"] = total.detach()
        if self.mae_parameters():  # the MAE's own loss on masked frames (its optimizer, MWM agent.py:138-146)
            mae_loss, terms = self.mae.loss(*self.mae_inputs(batch))
            extras["mae_loss"] = mae_loss
            metrics.update({k: v.detach() for k, v in terms.items()})
        return total, host_scalars(metrics), extras

    def mae_inputs(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """The frames ``(N, H, W, C)`` and rewards ``(N,)`` the MAE trains on: the batch's own MAE frames
        (``mae_obs``/``mae_reward``, :func:`agents.wm3c.fit.mae_frames`) where given, else the world
        model's batch, flattened and cut to its first ``model.mae_frames``."""
        if "mae_obs" in batch:
            return batch["mae_obs"], batch["mae_reward"]
        frames = batch["obs"].reshape(-1, *self.obs_shape)
        n = self.cfg.model.mae_frames or frames.shape[0]
        return frames[:n], batch["reward"].reshape(-1)[:n]

    def _mae_step(self, mae_opt: torch.optim.Optimizer, mae_step: int) -> float:
        """Clip the MAE's gradients and step its optimizer at the lr of its ``mae_step``-th update (a
        linear warmup, MWM configs.yaml:60, warmup 2500); the gradient norm."""
        o = self.cfg.optim
        for group in mae_opt.param_groups:
            group["lr"] = o.mae_lr * min(1.0, (mae_step + 1) / o.mae_warmup) if o.mae_warmup else o.mae_lr
        norm = float(nn.utils.clip_grad_norm_(self.mae_parameters(), o.mae_grad_clip))
        mae_opt.step()
        return norm

    def mae_update(
        self, batch: dict[str, torch.Tensor], optimizers: dict[str, torch.optim.Optimizer], mae_step: int
    ) -> dict[str, float]:
        """One update of the MAE alone (its loss, its optimizer; the world model does not move, ``step``
        does not advance): the MAE-only updates before the world model starts (MWM train.py:189-190).
        ``batch``: MAE frames (``mae_obs``, ``mae_reward``) or a world-model batch; ``mae_step``: how
        many MAE updates came before (its lr warmup)."""
        if not self.mae_parameters():
            raise ValueError("mae_update needs encoder mae with a trainable MAE (it is frozen or absent)")
        self.train()
        loss, terms = self.mae.loss(*self.mae_inputs(batch))
        mae_opt = optimizers["mae"]
        mae_opt.zero_grad(set_to_none=True)
        loss.backward()
        metrics = host_scalars({k: v.detach() for k, v in terms.items()})
        metrics["grad/mae_norm"] = self._mae_step(mae_opt, mae_step)
        return metrics

    def update(
        self, batch: dict[str, torch.Tensor], optimizers: dict[str, torch.optim.Optimizer], extras_out=None
    ) -> dict[str, float]:
        """One training step of the world model (and of the MINE estimators); advances ``step``.

        ``extras_out``: a dict that receives the loss's extras (the posterior states, for the behaviour).
        """
        self.train()
        step = int(self.step)
        total, metrics, extras = self.loss(batch, step)
        if extras_out is not None:
            extras_out.update(extras)
        opt = optimizers["model"]
        opt.zero_grad(set_to_none=True)
        mae_opt = optimizers.get("mae") if "mae_loss" in extras else None
        if mae_opt is not None:  # one backward: the MAE's loss reaches only the MAE, the model's never does
            mae_opt.zero_grad(set_to_none=True)
            (total + extras["mae_loss"]).backward()
        else:
            total.backward()
        if self.token_rows is not None and self.token_embedding.weight.grad is not None:
            self.token_embedding.weight.grad.mul_(self.token_rows)  # adaptation: only novel tokens' rows move
        metrics["grad/model_norm"] = nn.utils.clip_grad_norm_(self.world_model_parameters(), self.cfg.optim.grad_clip)
        opt.step()
        if mae_opt is not None:  # its warmup counts the MAE-only updates that came first
            metrics["grad/mae_norm"] = self._mae_step(mae_opt, self.cfg.optim.mae_pretrain_updates + step)
        if "mine_inputs" in extras and self.schedules(step)["optimize_mine"]:
            label, x, shared, _ = extras["mine_inputs"]
            for _ in range(self.cfg.mine.mine_updates):  # a fresh shuffle of the labels each time
                perm = torch.randperm(x.shape[0], device=x.device)
                mine_loss, bounds = self.mine.estimator_loss(label, x, shared, perm)
                optimizers["mine"].zero_grad(set_to_none=True)
                mine_loss.backward()
                nn.utils.clip_grad_norm_(self.mine.parameters(), self.cfg.optim.grad_clip)
                optimizers["mine"].step()
            metrics["mine/loss"] = mine_loss.detach()
            grid = bounds.reshape(self.m, self.m)
            eye = torch.eye(self.m, dtype=torch.bool, device=grid.device)
            metrics["mine/max_mean"] = grid[eye].mean().detach()
            metrics["mine/min_mean"] = grid[~eye].mean().detach() if self.m > 1 else 0.0
        self.step += 1
        return host_scalars(metrics)
