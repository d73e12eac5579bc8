"""WM3C under the suite's agent protocol: ``act``/``act_batch``, ``reset(task)``, ``adapt(task, env, steps)``.

``compenv eval --agent wm3c:runs/NAME`` finds :func:`load_agent` through the ``compenv.agents``
entry point. A task the model was trained on acts with its row of the task table; any other task
acts zero-shot (the token-to-``z`` map, or the mean train ``z`` with ``zero_shot="mean"``).

``adapt`` is the paper's dynamics-only adaptation (appendix "Adaptation Details"): a new row of the
task table, started from the zero-shot map, and only the task encoder (that row and the map), the
representation and transition models, the decoding masks and the policy (actor and critic) are
trained; the encoder, the decoders and the reward and continuation heads stay frozen, bit for bit.
Token embeddings stay frozen too, except those of tokens no trained task has (a novel token), which
are trained. The sparsity threshold is ``adapt_sparsity_rate`` (0.35) and MINE is on from step 0.
With ``full=True`` every parameter is fine-tuned (the baselines' protocol).
"""

from __future__ import annotations

import copy
import os
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import compenv
from agents.common import load_checkpoint
from agents.wm3c.acting import PolicyState, stream_seed
from agents.wm3c.adapt import Adaptation
from agents.wm3c.behavior import Behavior
from agents.wm3c.config import ADDED_KEYS, WM3CConfig, wm3c_config_from_dict
from agents.wm3c.loop import AGENT, build_agent_parts
from agents.wm3c.planning import PlanSettings
from agents.wm3c.world_model import WorldModel

__all__ = ["NOT_DESCRIBED", "WM3CAgent", "load_agent", "load_run"]

#: config keys (by themselves, as :meth:`WM3CConfig.flat` names them) left out of :meth:`WM3CAgent.describe`:
#: they do not change what is learned
NOT_DESCRIBED = frozenset(
    {
        "seed",
        "eval_seed",
        "process_seed",  # identify's process draw; a trained agent's process is in its env settings
        "device",
        "log_every",
        "eval_every",
        "eval_episodes_per_task",
        "checkpoint_every",
        "steps",
        "episodes",
        "eval_episodes",
        "fit_size",
        "eval_size",
        "block_features",
        "imagine_horizon",
        "snapshot_every",
        "process_config",  # identify's process settings, likewise
        "eval_policy",  # how the agent acts is stamped from the agent itself (policy=sample), see describe()
    }
)


class WM3CAgent:
    """A trained WM3C (or baseline) model acting on a suite env's observations and its task's tokens."""

    def __init__(
        self,
        model: WorldModel,
        behavior: Behavior,
        cfg: WM3CConfig,
        tasks: list[str],
        family: str,
        *,
        env_kwargs: dict[str, Any] | None = None,
        source: str = "",
        step: int | None = None,
        deterministic: bool = True,
        full: bool = False,
        plan: PlanSettings | None = None,
    ):
        self.model, self.behavior, self.cfg = model, behavior, cfg
        self.tasks = list(tasks)  # row i of the task table is task tasks[i]
        self.family, self.env_kwargs = family, dict(env_kwargs or {})
        self.obs_shape = tuple(model.obs_shape)
        self.source, self.step, self.deterministic, self.full = source, step, deterministic, full
        #: ``policy=plan``: the world model plans each action (:mod:`agents.wm3c.planning`) instead of the actor
        self.plan = plan
        self.adapted_steps = 0
        self._task: compenv.TaskSpec | None = None
        self._policy: PolicyState | None = None
        self._batch: tuple[PolicyState, np.ndarray, np.ndarray] | None = None
        self._adapt: Any = None  # the running adaptation (its learner), see adapt()
        self._episodes: dict[str, int] = {}  # episodes started per task (or batch), for their random streams
        self._base = (model, behavior, list(tasks))  # what every new task's adaptation starts from
        self.train_meta: dict[str, Any] = {"tasks": list(tasks), "family": family, "env_kwargs": self.env_kwargs}

    # ------------------------------------------------------------------ protocol
    def describe(self) -> str:
        """The variant and every config key that shapes the policy (so reports of ablations never merge).

        Keys by themselves (unique across the config's sections) in :data:`agents.wm3c.config.FLAT_KEYS`
        order; a key of :data:`~agents.wm3c.config.ADDED_KEYS` only at another value than its default."""
        items = self.cfg.flat()
        added = ADDED_KEYS
        keys = ", ".join(
            f"{k}={v}" for k, v in items.items() if k not in NOT_DESCRIBED and not (k in added and v == added[k])
        )
        adapted = f", adapted={'full' if self.full else 'dynamics'}:{self.adapted_steps}" if self.adapted_steps else ""
        zero_shot = f", zero_shot={self.model.zero_shot}" if self.cfg.use_task_embedding else ""
        # greedy (the default) is unstamped, as the added keys at their defaults are
        policy = "" if self.deterministic else ", policy=sample"
        if self.plan is not None:
            policy = f", policy=plan({self.plan.describe(self.behavior.actor.discrete)})"
        return f"{self.cfg.variant}({keys}{zero_shot}{adapted}{policy})"

    def clone(self) -> WM3CAgent:
        """A snapshot for another env or test task: shares the (never changed in place) model, own state."""
        other = copy.copy(self)
        other._task, other._policy, other._batch, other._adapt = None, None, None, None
        other._episodes = {}
        return other

    def _episode_seed(self, key: str) -> int:
        """The seed of the next episode's random stream for ``key`` (a task, or the tasks of a batch):
        the run's seed, the key and how many episodes of it this copy has started, so that a copy's
        i-th episode of a task samples the same latents in every evaluation, whatever ran before."""
        count = self._episodes.get(key, 0)
        self._episodes[key] = count + 1
        return stream_seed(int(self.cfg.run.seed), key, count)

    def task_id(self, task: compenv.TaskSpec | str) -> int:
        """The task's row of the task table, or -1 (zero-shot) for a task the model has no row for."""
        name = compenv.get_task(task).name
        return self.tasks.index(name) if name in self.tasks else -1

    def reset(self, task: compenv.TaskSpec | str) -> None:
        self._task = compenv.get_task(task)
        if self._task.family != self.family:
            raise ValueError(
                f"this WM3C run was trained on the {self.family!r} family; task {self._task.name!r} "
                f"is of family {self._task.family!r}"
            )
        seed = self._episode_seed(self._task.name)
        self._policy = PolicyState(self.model, self.behavior, 1, seed=seed, plan=self.plan)

    def _check_obs(self, obs: np.ndarray, batch: bool) -> np.ndarray:
        obs = np.asarray(obs)
        shape = obs.shape[1:] if batch else obs.shape
        if tuple(shape) != self.obs_shape:
            settings = ", ".join(f"{k}={v}" for k, v in self.env_kwargs.items()) or "the defaults"
            raise ValueError(
                f"this WM3C run reads observations of shape {self.obs_shape}, got {tuple(shape)}; "
                f"evaluate with the run's env settings ({settings})"
            )
        return obs

    def act(self, obs: Any, info: dict[str, Any] | None = None) -> Any:
        if self._task is None or self._policy is None:
            raise RuntimeError("call reset(task) before act(): WM3C needs the task's tokens")
        obs = self._check_obs(obs, batch=False)
        task = np.array([self.task_id(self._task)])
        tokens = np.asarray(self._task.token_ids, dtype=np.int64)[None]
        action = self._policy.act(obs[None], task, tokens, self.deterministic)[0]
        return int(action) if self.behavior.actor.discrete else np.asarray(action, dtype=np.float32)

    def start_batch(self, tasks: list[compenv.TaskSpec | str]) -> None:
        """Start an episode in each of ``len(tasks)`` envs acted on together by :meth:`act_batch`."""
        specs = [compenv.get_task(t) for t in tasks]
        ids = np.array([self.task_id(s) for s in specs])
        tokens = np.stack([np.asarray(s.token_ids, dtype=np.int64) for s in specs])
        seed = self._episode_seed("|".join(s.name for s in specs))
        self._batch = (PolicyState(self.model, self.behavior, len(specs), seed=seed, plan=self.plan), ids, tokens)

    def act_batch(self, obs: Any, infos: Any = None) -> np.ndarray:
        """Actions for the observations of every env started by :meth:`start_batch`, in one forward pass."""
        if self._batch is None:
            raise RuntimeError("call start_batch(tasks) before act_batch()")
        policy, ids, tokens = self._batch
        return policy.act(self._check_obs(obs, batch=True), ids, tokens, self.deterministic)

    # ------------------------------------------------------------------ adaptation
    def adapt(self, task: compenv.TaskSpec | str, env: gym.Env, steps: int) -> None:
        """Adapt to ``task`` for ``steps`` env steps of ``env`` (dynamics only, or everything with ``full``).

        Repeated calls on the same task continue the same adaptation (replay and optimizers kept), so
        ``compenv.evaluate_adaptation``'s budgets are cumulative; another task starts afresh from the
        model as it was before any adaptation.
        """
        spec = compenv.get_task(task)
        if steps < 0:
            raise ValueError(f"steps must be >= 0, got {steps}")
        if self._adapt is None or self._adapt.task.name != spec.name:
            self._adapt = Adaptation(self, spec, full=self.full)
        if steps:
            self._adapt.run(env, int(steps))
        self.model, self.behavior = self._adapt.acting_parts()
        self.tasks = self._adapt.tasks
        self.adapted_steps = self._adapt.env_steps


def load_run(arg: str | os.PathLike, device: str = "cpu") -> tuple[dict[str, Any], WM3CConfig]:
    """The checkpoint payload and config of a ``wm3c train`` run folder (or its checkpoint file)."""
    path = Path(arg)
    ckpt = path / "checkpoint.pt" if path.is_dir() else path
    payload = load_checkpoint(ckpt, agent=AGENT, map_location=device)
    if "behavior" not in payload["modules"]:
        raise ValueError(
            f"{str(ckpt)!r} is a WM3C world model without a policy (from wm3c identify or pretrain); "
            "compenv eval and adapt need a `wm3c train` run"
        )
    cfg = wm3c_config_from_dict(payload["config"]).replace(device=device)
    return payload, cfg


def load_agent(
    arg: str | os.PathLike,
    deterministic: bool | None = None,
    full: bool = False,
    device: str = "cpu",
    zero_shot: str = "map",
) -> WM3CAgent:
    """The agent of a ``wm3c train`` run folder or checkpoint (the ``compenv.agents`` entry point).

    ``arg`` may carry options after ``?``: ``full`` (``adapt`` fine-tunes everything), ``mean``
    (a task without a row acts with the mean train ``z``), ``policy=sample`` or ``policy=mode`` (how
    the actor acts; ``stochastic`` is ``policy=sample``), ``policy=plan`` (the world model plans each
    action, :mod:`agents.wm3c.planning`) with ``plan_<setting>=<value>`` options of
    :class:`~agents.wm3c.planning.PlanSettings`, e.g. ``compenv eval --agent "wm3c:runs/NAME?mean"``
    or ``"wm3c:runs/NAME?policy=plan&plan_horizon=3"``.
    ``deterministic`` None (and no ``policy`` option): the run's ``eval_policy``.
    """
    text, _, query = str(arg).partition("?")
    planning, plan_options = False, {}
    for option in filter(None, query.split("&")):
        if option.startswith("plan_") and "=" in option:
            name, _, value = option[len("plan_") :].partition("=")
            plan_options[name] = value
        elif option == "policy=plan":
            planning = True
        elif option == "full":
            full = True
        elif option == "mean":
            zero_shot = "mean"
        elif option in ("stochastic", "policy=sample"):
            deterministic = False
        elif option == "policy=mode":
            deterministic = True
        else:
            raise ValueError(
                f"unknown wm3c agent option {option!r} in {str(arg)!r}; allowed: full, mean, policy=sample, "
                "policy=mode, policy=plan (with plan_<setting>=<value>), stochastic"
            )
    if plan_options and not planning:
        raise ValueError(f"plan_ options in {str(arg)!r} need policy=plan")
    plan = PlanSettings.from_options(plan_options) if planning else None
    if zero_shot not in ("map", "mean"):
        raise ValueError(f"zero_shot must be 'map' or 'mean', got {zero_shot!r}")
    payload, cfg = load_run(text, device)
    if deterministic is None:
        deterministic = cfg.run.eval_policy == "mode"
    meta = payload["extra"]["meta"]
    specs = [compenv.get_task(t) for t in meta["tasks"]]
    env = compenv.make(specs[0].name, **meta["env_kwargs"])
    try:
        model, behavior = build_agent_parts(cfg, env.observation_space, env.action_space, len(specs), meta["family"])
    finally:
        env.close()
    model.load_state_dict(payload["modules"]["world_model"])
    behavior.load_state_dict(payload["modules"]["behavior"])
    if plan is not None:
        plan.check(behavior.actor.action_dim, behavior.actor.discrete)
    model.eval()
    model.zero_shot = zero_shot
    tasks = list(meta["tasks"])
    agent = WM3CAgent(
        model,
        behavior,
        cfg,
        tasks,
        meta["family"],
        env_kwargs=meta["env_kwargs"],
        source=text,
        step=int(payload["step"]),
        deterministic=deterministic,
        full=full,
        plan=plan,
    )
    agent.train_meta = dict(meta)
    return agent
