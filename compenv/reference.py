"""Reference agents: uniformly random actions, Meta-World's scripted experts, CompSynth's planner and constant actions.

All follow the agent protocol of the suite: ``reset(task)`` at each episode start, then
``act(obs, info) -> action``. The expert and the planner are *privileged* (``privileged = True``):
they read the true state, which a learning agent is not given (``compenv.evaluate`` makes their
envs with ``privileged=True``, every other agent's without); reports stamp it. All three have
``clone()``, so ``compenv.evaluate`` may run each task's episodes whole on a copy of them in a
worker process (``stepping="episodes"``).
"""

from __future__ import annotations

import copy
import itertools
import warnings
from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from compenv._checks import int_at_least
from compenv.tasks.catalog import TaskSpec, get_task


class RandomAgent:
    """Uniformly random actions of the task's family (CompMW ``[-1, 1]^4``, CompSynth one of 3), seeded."""

    name = "random"

    def __init__(self, seed: int | None = None):
        self.seed = seed
        self.action_space = gym.spaces.Box(-1.0, 1.0, (4,), dtype=np.float32)
        self.action_space.seed(seed)
        self._spaces: dict[str, gym.Space] = {"metaworld": self.action_space}
        self._family = "metaworld"

    def reset(self, task: TaskSpec | str) -> None:
        """Use the action space of the task's family (the random agent ignores everything else)."""
        self._family = get_task(task).family
        if self._family not in self._spaces:
            from compenv.envs.synthetic.config import FAMILY, N_ACTIONS

            if self._family != FAMILY:
                raise ValueError(f"the random agent knows no action space of family {self._family!r}")
            space = gym.spaces.Discrete(N_ACTIONS)
            space.seed(self.seed)
            self._spaces[self._family] = space

    def clone(self) -> RandomAgent:
        """An independent copy that draws the same actions from here on as this agent would."""
        return copy.deepcopy(self)

    def act(self, obs: Any, info: dict[str, Any]) -> np.ndarray:
        return self._spaces[self._family].sample()

    def adapt(self, task: TaskSpec, env: gym.Env, steps: int) -> None:
        """Nothing to learn: the random agent stays random (a baseline for adaptation curves)."""


class ConstantAgent:
    """The same action at every step: a reference for CompSynth, whose actions are one of 3.

    On a process where what an action does depends on the task (``action_binding`` > 0), the best
    *single* constant action and each task's best constant action (:func:`best_constant_actions`)
    bound what a policy that reads the task but not the state can reach: an agent above them uses
    the state. ``compenv eval --agent constant:K`` evaluates it from the command line.
    """

    def __init__(self, action: int):
        from compenv.envs.synthetic.config import N_ACTIONS

        if isinstance(action, bool) or not isinstance(action, (int, np.integer)) or not 0 <= action < N_ACTIONS:
            raise ValueError(f"the constant action must be an int in [0, {N_ACTIONS}), got {action!r}")
        self.action = int(action)
        self.name = f"constant:{self.action}"

    def describe(self) -> str:
        return f"constant(action={self.action})"

    def clone(self) -> ConstantAgent:
        return copy.copy(self)

    def reset(self, task: TaskSpec | str) -> None:
        from compenv.envs.synthetic.config import FAMILY

        spec = get_task(task)
        if spec.family != FAMILY:
            raise ValueError(
                f"the constant agent acts in CompSynth's Discrete(3); task {spec.name!r} is of family {spec.family!r}"
            )

    def act(self, obs: Any, info: dict[str, Any]) -> int:
        return self.action


def best_constant_actions(reports: Mapping[int, Any]) -> dict[str, Any]:
    """The best single constant action and each task's best one, from reports of :class:`ConstantAgent`.

    ``reports`` maps each action to the report of ``constant:K`` on the same tasks and episodes.
    Returns ``{"single": K, "per_task": {task: K}, "report": Report}``: ``single`` has the highest
    mean over tasks of the per-task mean score; ``per_task`` is each task's best action (ties go to
    the lowest action); ``report`` holds, for each task, the episodes of its best action (agent
    ``constant:per-task``), so that it normalizes and compares like any report. The per-task choice
    sees the evaluation episodes: it bounds what a task-reading, state-blind policy scores on them.
    """
    from compenv.eval.report import Report

    if not reports:
        raise ValueError("best_constant_actions needs the report of at least one constant action")
    reports = {int(k): r for k, r in sorted(reports.items())}
    scores = {k: {t: float(v.mean()) for t, v in r.score_matrix().items()} for k, r in reports.items()}
    first = next(iter(reports))
    tasks = sorted(scores[first])
    for k, by_task in scores.items():
        if sorted(by_task) != tasks:
            raise ValueError(
                f"the report of constant:{k} has tasks {sorted(by_task)}, that of constant:{first} {tasks}"
            )
    single = max(scores, key=lambda k: (np.mean([scores[k][t] for t in tasks]), -k))
    best = {t: max(scores, key=lambda k: (scores[k][t], -k)) for t in tasks}
    episodes = [e for t in tasks for e in reports[best[t]].episodes if e.task == t]
    stamp = {**reports[first].stamp, "agent": "constant:per-task", "per_task_action": best}
    return {"single": single, "per_task": best, "report": Report(dict(reports[first].split), episodes, stamp)}


class ExpertAgent:
    """Meta-World's scripted policy for the task, driven by the true state in ``info["state"]``.

    It works in every observation mode, since a CompMW env made with ``privileged=True`` puts the
    39-float state into ``info`` (``compenv.evaluate`` makes them so for privileged agents).
    """

    name = "expert"
    privileged = True

    def __init__(self) -> None:
        self._policy = None
        self._task: TaskSpec | None = None

    def clone(self) -> ExpertAgent:
        """An independent copy (the scripted policies keep no state between steps)."""
        return copy.deepcopy(self)

    def reset(self, task: TaskSpec | str) -> None:
        from metaworld.policies import ENV_POLICY_MAP

        self._task = get_task(task)
        if self._task.metaworld_name not in ENV_POLICY_MAP:
            raise ValueError(f"Meta-World has no scripted policy for task {self._task.name!r}")
        self._policy = ENV_POLICY_MAP[self._task.metaworld_name]()

    def act(self, obs: Any, info: dict[str, Any]) -> np.ndarray:
        if self._policy is None:
            raise RuntimeError("call reset(task) before act()")
        if "state" not in info:
            raise KeyError(
                "the expert needs the true state in info['state']: make the CompMW env with privileged=True "
                "(compenv.evaluate does so for the expert)"
            )
        with warnings.catch_warnings():
            # the scripted policies warn whenever their P-control output leaves [-1, 1];
            # the expert clips to the action space, so the warning says nothing here
            warnings.simplefilter("ignore", UserWarning)
            action = self._policy.get_action(np.asarray(info["state"]))
        return np.clip(action, -1.0, 1.0).astype(np.float32)


#: The planner's default search horizon: every 3^h action sequence is scored. Measured on the
#: ``synthetic`` split (README, "CompSynth"): h = 1 to 6 all beat random on every task
#: (by 6 to 17 return at h = 4); the return grows with h up to 4 and then flattens, so 4 it is.
PLANNER_HORIZON = 4
#: How far (in observation units) ``o_t`` may be from the planner's noise-free ``g(s_t)``: far more
#: than the observation noise (0.01), far less than what a different process gives.
PLANNER_MATCH_TOLERANCE = 0.1


class PlannerAgent:
    """CompSynth's reference upper agent: receding-horizon search with the true process's noise-free means.

    At each step it scores every one of the ``3 ** horizon`` action sequences by the sum of the
    rewards it predicts with ``s' = SynthProcess.transition_mean(s, a, tokens)`` and ``r =
    SynthProcess.emit(s')[1]`` from the true latent ``info["latent"]``, and takes the first action
    of the best sequence. Privileged: it reads the true latent and knows the process, so it bounds
    what an agent that models the process well can reach (not an optimum: the noise is ignored).

    Args:
        horizon: length of the searched action sequences.
        process_seed, process_config: the process of the evaluated envs (their ``env_kwargs``);
            on a task's first step the planner checks that its process emits the observed ``o_t``.
    """

    name = "planner"
    privileged = True

    def __init__(
        self,
        horizon: int = PLANNER_HORIZON,
        process_seed: int = 0,
        process_config: Mapping[str, Any] | None = None,
    ):
        from compenv.envs.synthetic.config import N_ACTIONS
        from compenv.envs.synthetic.process import get_process

        self.horizon = int_at_least("horizon", horizon, 1)
        self.process = get_process(process_seed, process_config)
        #: every action sequence, (3^h, h); row k's first action is sequences[k, 0]
        self.sequences = np.array(list(itertools.product(range(N_ACTIONS), repeat=self.horizon)), dtype=np.int64)
        self._tokens: np.ndarray | None = None  # (n, 3): the token ids of each env acted on
        self._checked = False

    def describe(self) -> str:
        return f"planner(horizon={self.horizon})"

    def clone(self) -> PlannerAgent:
        other = copy.copy(self)
        other._tokens, other._checked = None, False
        return other

    @staticmethod
    def _token_ids(tasks: Sequence[TaskSpec | str]) -> np.ndarray:
        from compenv.envs.synthetic.config import FAMILY

        specs = [get_task(t) for t in tasks]
        for spec in specs:
            if spec.family != FAMILY:
                raise ValueError(
                    f"the planner plans with CompSynth's process; task {spec.name!r} is of family {spec.family!r}"
                )
        return np.array([s.token_ids for s in specs], dtype=np.int64)

    def reset(self, task: TaskSpec | str) -> None:
        self._tokens, self._checked = self._token_ids([task]), False

    def start_batch(self, tasks: Sequence[TaskSpec | str]) -> None:
        """Start an episode in each of ``len(tasks)`` envs, acted on together by :meth:`act_batch`."""
        self._tokens, self._checked = self._token_ids(tasks), False

    def act(self, obs: Any, info: dict[str, Any]) -> int:
        return int(self.act_batch(np.asarray(_observation(obs))[None], [info])[0])

    def act_batch(self, obs: Any, infos: Sequence[dict[str, Any]]) -> np.ndarray:
        """The planned action of each env, from the true latents in ``infos[i]["latent"]``."""
        if self._tokens is None:
            raise RuntimeError("call reset(task) or start_batch(tasks) before acting: the planner needs the tokens")
        if any("latent" not in info for info in infos):
            raise KeyError(
                "the planner needs the true latent in info['latent']: make the CompSynth env with privileged=True "
                "(compenv.evaluate does so for the planner)"
            )
        latents = np.stack([np.asarray(info["latent"], dtype=np.float64) for info in infos])
        if len(latents) != len(self._tokens):
            raise ValueError(f"{len(latents)} observations for {len(self._tokens)} started envs")
        if not self._checked:
            self._check_process(np.asarray(_observation(obs), dtype=np.float64), latents)
            self._checked = True
        return self.plan(latents, self._tokens)

    def plan(self, latents: np.ndarray, token_ids: np.ndarray) -> np.ndarray:
        """First action ``(n,)`` of the best sequence for each latent ``(n, 6)`` under token ids ``(n, 3)``."""
        n, k = len(latents), len(self.sequences)
        states = np.repeat(np.asarray(latents, dtype=np.float64), k, axis=0)  # (n * 3^h, 6)
        tokens = np.repeat(np.asarray(token_ids, dtype=np.int64), k, axis=0)
        actions = np.tile(self.sequences, (n, 1))
        total = np.zeros(n * k)
        for step in range(self.horizon):
            states = self.process.transition_mean(states, actions[:, step], tokens)
            total += self.process.emit(states)[1]
        best = total.reshape(n, k).argmax(axis=1)
        return self.sequences[best, 0]

    def _check_process(self, obs: np.ndarray, latents: np.ndarray) -> None:
        from compenv.envs.synthetic.config import OBS_DIM

        if obs.shape[-1:] != (OBS_DIM,):
            return
        worst = float(np.abs(obs - self.process.emit(latents)[0]).max())
        if worst > PLANNER_MATCH_TOLERANCE:
            raise ValueError(
                f"the planner's process ({self.process!r}) does not emit the env's observations (off by {worst:.3g}):"
                " build it with the env's process_seed and process_config"
            )


def _observation(obs: Any) -> Any:
    """A CompSynth observation without its tokens (``include_tokens=True`` observes a Dict)."""
    return obs["observation"] if isinstance(obs, Mapping) else obs


def run_episode(env: gym.Env, agent: Any, seed: int | None = None) -> dict[str, Any]:
    """One episode of ``agent`` on a CompMW ``env``: success (at any step), return, length and
    the first step at which success occurred (``None`` if never). The expert needs an env made with
    ``privileged=True``."""
    task = get_task(env.unwrapped.task.name)
    if hasattr(agent, "reset"):
        agent.reset(task)
    obs, info = env.reset(seed=seed)
    total, length, first_success = 0.0, 0, None
    done = False
    while not done:
        obs, reward, terminated, truncated, info = env.step(agent.act(obs, info))
        total += float(reward)
        length += 1
        if info["success"] and first_success is None:
            first_success = length
        done = terminated or truncated
    return {
        "task": task.name,
        "success": first_success is not None,
        "return": total,
        "length": length,
        "first_success_step": first_success,
    }
