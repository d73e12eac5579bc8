"""MT-SAC under the suite's agent protocol: ``act``/``act_batch``, ``reset(task)``, ``adapt(task, env, steps)``.

``compenv eval --agent mtsac:runs/NAME`` finds :func:`load_agent` through the ``compenv.agents``
entry point (the suite imports no agent). ``adapt`` is full fine-tuning, as the paper does for
MT-SAC: every parameter (encoder, token embedding, actor, critics, temperature) is trained on the
new task with a fresh replay buffer.
"""

from __future__ import annotations

import copy
import os
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th

import compenv
from agents.common import config_to_dict
from agents.mtsac.config import PIXEL_ONLY_KEYS, STATE_ONLY_KEYS, MTSACConfig

#: config keys left out of :meth:`MTSACAgent.describe`: they do not change the learned policy
NOT_DESCRIBED = frozenset(
    {
        "seed",
        "eval_seed",
        "test_tasks",
        "vectorization_mode",
        "torch_threads",
        "log_every",
        "eval_every",
        "eval_episodes",
        "final_eval_episodes",
        "checkpoint_every",
        "save_replay",
    }
)


def _flat(data: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in data.items():
        if isinstance(value, dict):
            out.update(_flat(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def _short(value: Any) -> str:
    if isinstance(value, list | tuple):
        return "[" + ",".join(str(v) for v in value) + "]"
    return "all" if value is None else str(value)


def _obs_mode_of(value: np.ndarray, batched: bool) -> str:
    """``"pixels"`` or ``"state"`` by the shape of a bare observation (``(H, W, 3)`` or ``(39,)``)."""
    ndim = value.ndim - int(batched)
    return "pixels" if ndim == 3 else "state" if ndim == 1 else f"an array of shape {value.shape}"


class MTSACAgent:
    """A trained MT-SAC policy acting on pixels or Meta-World's state vector (the run's ``obs_mode``)
    and the task's tokens (never a task index)."""

    def __init__(
        self,
        policy: Any,
        cfg: MTSACConfig,
        source: str = "",
        step: int | None = None,
        log_temperatures: th.Tensor | None = None,
        deterministic: bool = True,
    ):
        self.policy, self.cfg, self.source, self.step = policy, cfg, source, step
        self.log_temperatures = log_temperatures
        self.deterministic = deterministic
        self._tokens: np.ndarray | None = None
        self._batch_tokens: np.ndarray | None = None  # (n, components): the envs started by start_batch
        self._adapt_model: Any = None
        self._adapt_task: str | None = None
        # the checkpoint's policy, never trained here: every new task's fine-tuning starts from it
        self._base_policy = policy
        self.adapted_steps = 0  # fine-tuning steps behind self.policy (0 for the checkpoint as trained)

    def describe(self) -> str:
        """The agent and every config key that shapes its policy (training and fine-tuning), so that
        ``compenv.Report.merge`` (which compares this) merges the seeds of one config and refuses to
        merge ablations; without the run path and the keys that do not change what is learned
        (:data:`NOT_DESCRIBED`: the seed, the test tasks, logging, evaluation, checkpointing, threads)
        and the keys of the other observation mode (a state run has no image size or conv encoder)."""
        items = _flat(config_to_dict(self.cfg))
        skip = NOT_DESCRIBED | (PIXEL_ONLY_KEYS if self.cfg.obs_mode == "state" else STATE_ONLY_KEYS)
        return "mtsac(" + ", ".join(f"{k}={_short(v)}" for k, v in items.items() if k not in skip) + ")"

    def clone(self) -> MTSACAgent:
        """A snapshot for another env or another test task, acting as this agent acts now.

        It shares ``self.policy``, which nothing changes in place (``adapt`` trains its own model and
        ends with a copy of its policy), so the snapshot stays as it is while this agent adapts on. It
        does not carry the fine-tuning state (replay, optimizers): ``adapt`` on a clone starts a new
        fine-tuning from the checkpoint.
        """
        other = copy.copy(self)
        other._tokens, other._batch_tokens, other._adapt_model, other._adapt_task = None, None, None, None
        return other

    def reset(self, task: compenv.TaskSpec) -> None:
        self._tokens = np.asarray(task.token_ids, dtype=np.int64)

    # ------------------------------------------------------------------ acting
    def _mode_error(self, got: str, where: str = "") -> ValueError:
        mode = self.cfg.obs_mode
        hint = f"--env obs_mode={mode}" + (f" --env size={self.cfg.size}" if mode == "pixels" else "")
        return ValueError(
            f"{where}this MT-SAC checkpoint was trained with obs_mode={mode!r}, the env gives obs_mode={got!r}; "
            f"evaluate with obs_mode={mode!r} ({hint})"
        )

    def _observation(self, obs: Any, batched: bool, where: str = "") -> tuple[np.ndarray, Any]:
        """The run's observation entry (pixels or state) of ``obs`` and the tokens it carries, if any;
        an observation of another mode is an error naming both."""
        key = self.cfg.obs_mode
        if isinstance(obs, dict):
            if key not in obs:
                raise self._mode_error("+".join(k for k in ("pixels", "state") if k in obs) or str(sorted(obs)), where)
            return np.asarray(obs[key]), obs.get("tokens")
        value = np.asarray(obs)
        got = _obs_mode_of(value, batched)
        if got != key:
            raise self._mode_error(got, where)
        return value, None

    def _check_shape(self, value: np.ndarray, n: int | None, where: str = "") -> None:
        if self.cfg.obs_mode == "pixels":
            want = (self.cfg.size, self.cfg.size, 3)
            if value.shape != (want if n is None else (n, *want)):
                envs = "" if n is None else f"{n} envs of "
                raise ValueError(
                    f"{where}this MT-SAC checkpoint was trained on {envs}{want} pixels, got {value.shape}; evaluate "
                    f"with size={self.cfg.size}, action_repeat={self.cfg.action_repeat} (compenv eval --env "
                    f"size={self.cfg.size})"
                )
            return
        want_state = tuple(self.policy.observation_space["state"].shape)
        if value.shape != (want_state if n is None else (n, *want_state)):
            envs = "" if n is None else f"{n} envs of "
            raise ValueError(f"{where}this MT-SAC checkpoint acts on {envs}{want_state} states, got {value.shape}")

    def _layout(self, value: np.ndarray) -> np.ndarray:
        """An observation (or a batch) in the policy's layout: channel-first pixels, float32 states."""
        if self.cfg.obs_mode == "pixels":
            return np.moveaxis(value, -1, -3)
        return value.astype(np.float32)

    def _observation_tokens(self, obs: Any, info: dict[str, Any] | None) -> tuple[np.ndarray, np.ndarray]:
        """The observation (pixels or state, the run's mode) and the tokens of one env's step."""
        value, tokens = self._observation(obs, batched=False)
        if tokens is None and info is not None and "token_ids" in info:
            tokens = info["token_ids"]
        if tokens is None:
            tokens = self._tokens
        if tokens is None:
            raise ValueError("MT-SAC needs the task's tokens: call reset(task) or pass info with 'token_ids'")
        self._check_shape(value, None)
        return value, np.asarray(tokens, dtype=np.int64)

    def act(self, obs: Any, info: dict[str, Any] | None = None) -> np.ndarray:
        value, tokens = self._observation_tokens(obs, info)
        batch = {self.cfg.obs_mode: self._layout(value)[None], "tokens": tokens[None]}
        action, _ = self.policy.predict(batch, deterministic=self.deterministic)
        return np.asarray(action[0], dtype=np.float32)

    def start_batch(self, tasks: list[compenv.TaskSpec | str]) -> None:
        """Start an episode in each of ``len(tasks)`` envs, acted on together by :meth:`act_batch`."""
        self._batch_tokens = np.stack([np.asarray(compenv.get_task(t).token_ids, dtype=np.int64) for t in tasks])

    def act_batch(self, obs: Any, infos: Any = None) -> np.ndarray:
        """The actions ``(n, 4)`` for the stacked observations of the envs started by :meth:`start_batch`,
        in one forward pass."""
        if self._batch_tokens is None:
            raise RuntimeError("call start_batch(tasks) before act_batch()")
        value, _ = self._observation(obs, batched=True, where="act_batch: ")
        self._check_shape(value, len(self._batch_tokens), where="act_batch: ")
        batch = {self.cfg.obs_mode: self._layout(value), "tokens": self._batch_tokens}
        action, _ = self.policy.predict(batch, deterministic=self.deterministic)
        return np.asarray(action, dtype=np.float32)

    # ------------------------------------------------------------------ adaptation
    def adapt(self, task: compenv.TaskSpec | str, env: gym.Env, steps: int) -> None:
        """Fine-tune every parameter on ``task`` for ``steps`` environment steps of ``env``.

        Repeated calls on the same task continue the same fine-tuning (replay and optimizers
        kept), so ``compenv.evaluate_adaptation``'s budgets are cumulative; a call on another task
        starts a new fine-tuning from the checkpoint's policy. ``env`` keeps the seed it was reset
        with (the protocol's), and the RNGs of the fine-tuning (global numpy/torch/random, random
        actions) are seeded from ``env``'s generator, so each task and budget gets its own stream.
        """
        from stable_baselines3.common.utils import set_random_seed

        from agents.mtsac.envs import SuiteVecEnv, TokenObservation
        from agents.mtsac.model import build_model

        task = compenv.get_task(task)
        if self.cfg.torch_threads > 0:  # as in training: torch threads would starve the CPU renderer
            th.set_num_threads(self.cfg.torch_threads)
        if steps < 0:
            raise ValueError(f"steps must be >= 0, got {steps}")
        if steps == 0:
            return
        try:
            wrapped = TokenObservation(env, task.token_ids, compenv.get_family(task.family).nvec, self.cfg.obs_mode)
        except ValueError as err:
            raise ValueError(f"adapt: {err}") from None
        if self.cfg.obs_mode == "pixels":
            pixels_shape = wrapped.observation_space["pixels"].shape
            if pixels_shape != (self.cfg.size, self.cfg.size, 3):
                raise ValueError(
                    f"adapt: this MT-SAC checkpoint needs {self.cfg.size}x{self.cfg.size} pixels, the env gives "
                    f"{pixels_shape}; make the env with size={self.cfg.size}"
                )
        # drawn before SB3 resets the env (with no seed: it goes on from the protocol's reset seed)
        seed = int(env.unwrapped.np_random.integers(2**31 - 1))
        vec = gym.vector.SyncVectorEnv([lambda: wrapped], autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
        venv = SuiteVecEnv(vec, [task.name], self.cfg.obs_mode)
        if self._adapt_model is None or self._adapt_task != task.name:
            cfg = self.cfg
            model = build_model(
                cfg,
                venv,
                n_temperatures=1,
                buffer_size=cfg.adapt_buffer_size,
                learning_starts=cfg.adapt_learning_starts,
                seeded=False,
            )
            model.policy.load_state_dict(copy.deepcopy(self._base_policy.state_dict()))
            # start from the train tasks' geometric-mean temperature (the mean of their logs)
            if self.log_temperatures is not None:
                with th.no_grad():
                    model.log_ent_coef.fill_(float(self.log_temperatures.mean()))
            self._adapt_model, self._adapt_task = model, task.name
            self.adapted_steps = 0
            reset = True
        else:
            self._adapt_model.set_env(venv)  # learn resets it: the last episode ends where it stopped
            self._adapt_model.replay_buffer.truncate_last()
            reset = False
        set_random_seed(seed)
        self._adapt_model.action_space.seed(seed)  # SB3's random actions before adapt_learning_starts
        self._adapt_model.learn(total_timesteps=int(steps), reset_num_timesteps=reset, log_interval=None)
        # a copy: the fine-tuned model trains on at the next call, clones taken now must not change
        self.policy = _policy_copy(self._adapt_model.policy, self.cfg)
        self.adapted_steps += int(steps)


def _policy_copy(policy: Any, cfg: MTSACConfig) -> Any:
    """A new policy (in eval mode) with ``policy``'s parameters (a deepcopy fails on SB3's cached tensors)."""
    from agents.mtsac.model import policy_kwargs
    from agents.mtsac.networks import MTSACPolicy

    other = MTSACPolicy(policy.observation_space, policy.action_space, lambda _: cfg.lr, **policy_kwargs(cfg))
    other.load_state_dict(policy.state_dict())
    other.set_training_mode(False)
    return other.to(policy.device)


def load_agent(arg: str | os.PathLike, deterministic: bool = True) -> MTSACAgent:
    """The agent of an MT-SAC run folder or checkpoint file (the ``compenv.agents`` entry point).

    Applies the run's ``torch_threads`` (1 in every preset) to this process, as training does: on a
    CPU machine torch's threads otherwise compete with the software renderer for the cores.
    """
    from agents.mtsac.model import policy_kwargs, read_checkpoint
    from agents.mtsac.networks import MTSACPolicy
    from agents.mtsac.spaces import space_from_data

    payload, cfg, _ = read_checkpoint(arg)
    if cfg.torch_threads > 0:
        th.set_num_threads(cfg.torch_threads)
    extra = payload["extra"]
    obs_space, action_space = space_from_data(extra["observation_space"]), space_from_data(extra["action_space"])
    policy = MTSACPolicy(obs_space, action_space, lambda _: cfg.lr, **policy_kwargs(cfg))
    policy.load_state_dict(payload["modules"]["policy"])
    policy.set_training_mode(False)
    return MTSACAgent(
        policy,
        cfg,
        source=str(arg),
        step=int(payload["step"]),
        log_temperatures=extra["log_ent_coef"],
        deterministic=deterministic,
    )
