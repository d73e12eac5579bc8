"""Where a WM3C policy on CompSynth fails to read the state: the process, the world model, the actor.

A trained ``wm3c train`` run on a CompSynth split acts greedily on fresh episodes (real env, true
latents kept). At the visited states it measures, against the true process (the planner's model):

1. **Headroom and predictability.** The true best action is the planner's (every 3^4 sequence
   scored by the process's noise-free means). Per task: how often it differs from the task's best
   constant action (chosen, as the references do, on the protocol's episodes), and by how much the
   planner's score and the true return of the actor after each action (Monte Carlo through the real
   process, the agent's own filter reading the sampled observations) prefer it. Then how well the
   best action can be predicted (classifiers trained on half the episodes, tested on the others)
   from the task alone, from observation and task, from the true latent and task, and from what the
   actor reads (the model's reward features).
2. **The world model.** For each action from the agent's posterior: the predicted one-step reward,
   the model's own 4-step search score and the imagined discounted reward sum under the actor, set
   against the true ones: argmax agreement (beside the per-task constant action's), the correlation
   of the per-state centred values (what ranking actions in one state takes) and pooled ranks.
3. **The critic and the actor.** The imagined lambda-return of each first action minus the
   critic's value (the advantage the actor's gradient reads) against the true one; its noise across
   imagined samples against its spread across actions; the actor's probabilities across states.

    python scripts/diagnose_control.py RUN [--episodes 8] [--probe-states 30] [--samples 8] \\
        [--seed 100] [--out diag.json]

Only CompSynth runs (Discrete(3) actions, the process known): the truth comes from its latents.

Over 400 lines, for a reason: one diagnostic, whose three parts read the same visited states and
the same true returns and are printed as one set of tables; each measurement is its own function.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch

import compenv
from agents.wm3c.acting import PolicyState
from agents.wm3c.agent import WM3CAgent, load_agent
from agents.wm3c.behavior import Behavior, lambda_returns
from agents.wm3c.planning import PlanSettings, tree_returns
from agents.wm3c.world_model import State
from compenv.envs.synthetic.config import DRAWS_PER_STEP, FAMILY, LATENT_DIM, N_ACTIONS
from compenv.envs.synthetic.process import SynthProcess, get_process
from compenv.reference import PLANNER_HORIZON, PlannerAgent, best_constant_actions
from compenv.tasks.splits import load_split

__all__ = ["collect", "diagnose", "main"]


# ---------------------------------------------------------------------------------------------- collection
def collect(agent: WM3CAgent, tasks: list[str], episodes: int, seed: int, length: int) -> dict[str, Any]:
    """Greedy episodes of ``agent`` on each task (real envs, ``privileged`` latents), all envs in one batch.

    Returns per visited state ``t`` (before acting): the true latent, the observation, the agent's
    posterior, the task (row id, token ids, index into ``tasks``), the episode id and the actor's
    probabilities; and each episode's return."""
    specs = [compenv.get_task(t) for t in tasks for _ in range(episodes)]
    envs = [compenv.make(s.name, length=length, privileged=True, **agent.env_kwargs) for s in specs]
    ids = np.array([agent.task_id(s) for s in specs])
    tokens = np.stack([np.asarray(s.token_ids, dtype=np.int64) for s in specs])
    which = np.repeat(np.arange(len(tasks)), episodes)
    policy = PolicyState(agent.model, agent.behavior, len(specs), seed=seed)
    obs, lat = [], []
    for i, env in enumerate(envs):
        o, info = env.reset(seed=seed * 100_003 + i)
        obs.append(o)
        lat.append(info["latent"])
    obs, lat = np.stack(obs), np.stack(lat)
    rec: dict[str, list] = {k: [] for k in ("latent", "obs", "deter", "stoch", "logits", "probs", "action", "t")}
    returns = np.zeros(len(envs))
    task_t, tok_t = torch.as_tensor(ids), torch.as_tensor(tokens)
    for t in range(length):
        action = policy.act(obs, ids, tokens, deterministic=True)
        post = policy.state
        with torch.no_grad():
            feat = Behavior.policy_features(agent.model, post, task_t, tok_t)
            probs = agent.behavior.actor.dist(feat).probs.numpy()
        for k, v in (("deter", post.deter), ("stoch", post.stoch), ("logits", post.logits)):
            rec[k].append(v.numpy().copy())
        rec["latent"].append(lat.copy())
        rec["obs"].append(obs.copy())
        rec["probs"].append(probs)
        rec["action"].append(np.asarray(action))
        rec["t"].append(np.full(len(envs), t))
        new_obs, new_lat = [], []
        for i, env in enumerate(envs):
            o, r, _, _, info = env.step(int(action[i]))
            returns[i] += r
            new_obs.append(o)
            new_lat.append(info["latent"])
        obs, lat = np.stack(new_obs), np.stack(new_lat)
    for env in envs:
        env.close()
    # time-major lists (T, n, ...) -> one flat batch, env-major (env i's states are contiguous)
    out = {k: np.stack(v, 1).reshape(-1, *np.asarray(v[0]).shape[1:]) for k, v in rec.items()}
    n = len(envs)
    out.update(
        row=np.repeat(ids, length),
        tokens=np.repeat(tokens, length, axis=0),
        task=np.repeat(which, length),
        episode=np.repeat(np.arange(n), length),
        returns=returns,
        episode_task=which,
    )
    return out


# ---------------------------------------------------------------------------------------------- the truth
def planner_scores(process: SynthProcess, latents: np.ndarray, tokens: np.ndarray, horizon: int) -> np.ndarray:
    """``(n, 3)``: for each first action, the best sum of ``horizon`` noise-free rewards (the planner's score)."""
    planner = PlannerAgent(horizon=horizon, process_seed=process.process_seed, process_config=process.config)
    seqs = planner.sequences
    n, k = len(latents), len(seqs)
    states = np.repeat(latents, k, axis=0)
    tok = np.repeat(tokens, k, axis=0)
    acts = np.tile(seqs, (n, 1))
    total = np.zeros(n * k)
    for step in range(horizon):
        states = process.transition_mean(states, acts[:, step], tok)
        total += process.emit(states)[1]
    total = total.reshape(n, k)
    return np.stack([total[:, seqs[:, 0] == a].max(1) for a in range(N_ACTIONS)], 1)


def one_step_rewards(process: SynthProcess, latents: np.ndarray, tokens: np.ndarray) -> np.ndarray:
    """``(n, 3)``: the noise-free reward of the state each action leads to (from the transition's mean)."""
    cols = [
        process.emit(process.transition_mean(latents, np.full(len(latents), a), tokens))[1] for a in range(N_ACTIONS)
    ]
    return np.stack(cols, 1)


def _repeat_state(state: State, times: int) -> State:
    return State(*(torch.repeat_interleave(getattr(state, f), times, 0) for f in ("deter", "stoch", "logits")))


def true_actor_returns(
    agent: WM3CAgent,
    process: SynthProcess,
    data: dict[str, Any],
    pick: np.ndarray,
    *,
    samples: int,
    horizon: int,
    seed: int,
) -> np.ndarray:
    """``(m, 3, samples)``: the discounted sum of ``horizon`` true rewards after each first action, then
    the actor (sampled, as in imagination) acting on the agent's filter of the sampled observations.

    The three actions' rollouts of one sample share their random numbers (the process's noise and
    torch's draws), so that their differences carry little of the return's own noise."""
    model, behavior, gamma = agent.model, agent.behavior, agent.cfg.behavior.discount
    m = len(pick)
    tok = np.repeat(data["tokens"][pick], samples, axis=0)
    task_idx = process.task_index(tok)
    start = State(*(torch.as_tensor(data[f][pick]) for f in ("deter", "stoch", "logits")))
    row_t, tok_t = torch.as_tensor(np.repeat(data["row"][pick], samples)), torch.as_tensor(tok)
    out = np.zeros((N_ACTIONS, m * samples))
    with torch.no_grad():
        ctx = model.context(tok_t, len(tok))
        first = torch.zeros(len(tok))
        for first_action in range(N_ACTIONS):
            rng = np.random.default_rng(seed)
            torch.manual_seed(seed)
            lat = np.repeat(data["latent"][pick], samples, axis=0)
            state = _repeat_state(start, samples)
            action = np.full(len(lat), first_action)
            for k in range(horizon):
                noise = rng.standard_normal((len(lat), DRAWS_PER_STEP))
                lat = process.step_checked(lat, action, task_idx, noise[:, :LATENT_DIM])
                obs, reward = process.observe(lat, noise[:, LATENT_DIM:])
                out[first_action] += gamma**k * reward
                prev = behavior.actor.encode(torch.as_tensor(action))
                embed = model.post_embed(model.embed(torch.as_tensor(obs, dtype=torch.float32)))
                state, _ = model.observe_step(state, prev, first, embed, ctx)
                feat = Behavior.policy_features(model, state, row_t, tok_t)
                action = behavior.actor.act(feat, deterministic=False).numpy()
    return out.reshape(N_ACTIONS, m, samples).transpose(1, 0, 2)


def model_search(agent: WM3CAgent, horizon: int = PLANNER_HORIZON) -> WM3CAgent:
    """A policy from the run's world model alone: the agent with ``policy=plan`` (every 3^h action
    sequence scored by the model's predicted rewards through the prior's modes, no critic;
    :mod:`agents.wm3c.planning`), the first action of the best.

    Set against the actor on the same episodes, it says whether the world model knows enough to beat
    each task's best constant action (then the actor-critic loses it) or not."""
    searcher = agent.clone()
    searcher.plan = PlanSettings(horizon=int(horizon), value=False)
    return searcher


def search_scores(
    agent: WM3CAgent, start: State, row: torch.Tensor, tok: torch.Tensor, seqs: torch.Tensor
) -> np.ndarray:
    """``(m, 3)``: for each first action, the model's best plan score (:func:`agents.wm3c.planning.tree_returns`,
    no critic) over the sequences ``seqs`` (every 3^h of them, in product order), from the states ``start``."""
    total = tree_returns(agent.model, agent.behavior, start, row, tok, seqs.shape[1], value=False).numpy()
    first = seqs[:, 0].numpy()
    return np.stack([total[:, first == a].max(1) for a in range(N_ACTIONS)], 1)


def policy_scores(agent: WM3CAgent, split: str, phase: str, horizons: tuple[int, ...]) -> dict[str, float]:
    """Normalized score (per task ``(return - random) / (planner - random)``, mean over tasks) on the
    protocol's episodes (5 a task, seed 0) of the actor (greedy), of :func:`model_search` at each
    horizon and of each task's best constant action."""
    kw = agent.env_kwargs
    run = lambda a: compenv.evaluate(a, split, phase=phase, episodes=5, seed=0, progress=False, **kw)  # noqa: E731
    means = lambda r: {t: float(v.mean()) for t, v in r.score_matrix().items()}  # noqa: E731
    low, high = means(run("random")), means(run("planner"))
    norm = lambda r: float(np.mean([(v - low[t]) / (high[t] - low[t]) for t, v in means(r).items()]))  # noqa: E731
    constants = {k: run(f"constant:{k}") for k in range(N_ACTIONS)}
    out = {
        "actor (greedy)": norm(run(agent)),
        "best constant per task": norm(best_constant_actions(constants)["report"]),
    }
    for h in horizons:
        out[f"model search, h={h}"] = norm(run(model_search(agent, h)))
    return out


# ---------------------------------------------------------------------------------------------- the model
def model_predictions(
    agent: WM3CAgent, data: dict[str, Any], pick: np.ndarray, samples: int, plan_horizon: int, seed: int
) -> dict[str, np.ndarray]:
    """The model's view of each first action from the posterior at each picked state.

    ``reward1 (m, 3)``: predicted reward of the next state (mean over ``samples`` prior draws);
    ``plan (m, 3)``: the model's own ``plan_horizon``-step search score (prior modes, no sampling);
    ``imagined (m, 3, samples)``: discounted predicted reward sum over the behaviour horizon, then
    the actor (as :meth:`Behavior.imagine`); ``ret (m, 3, samples)``: its lambda-return with the
    critic; ``value (m,)``: the critic's value of the start state."""
    model, behavior, cfg = agent.model, agent.behavior, agent.cfg.behavior
    m = len(pick)
    start = State(*(torch.as_tensor(data[f][pick]) for f in ("deter", "stoch", "logits")))
    row = torch.as_tensor(data["row"][pick])
    tok = torch.as_tensor(data["tokens"][pick])
    out: dict[str, list] = {"imagined": [], "ret": [], "reward1": []}
    with torch.no_grad():
        value = behavior.critic.mean(behavior.critic(Behavior.policy_features(model, start, row, tok)))
        row_r, tok_r = torch.repeat_interleave(row, samples), torch.repeat_interleave(tok, samples, 0)
        ctx = model.context(tok_r, len(row_r))
        z = model.task_vector(row_r, tok_r)
        disc = torch.tensor([cfg.discount**k for k in range(cfg.horizon)])[:, None]
        for first_action in range(N_ACTIONS):  # the behaviour horizon's imagination, first action forced
            torch.manual_seed(seed)  # the same draws for each first action (common random numbers)
            state = _repeat_state(start, samples)
            action = torch.full((len(row_r),), first_action)
            feats, conts = [], []
            for k in range(cfg.horizon + 1):
                heads, _ = model.features(state, row_r, tok_r, heads=("reward", "cont"), z=z, penalties=False)
                feats.append(heads["reward"])
                conts.append(heads["cont"])
                if k == cfg.horizon:
                    break
                if k > 0:
                    action = behavior.actor.act(heads["reward"], deterministic=False)
                state = model.img_step(state, behavior.actor.encode(action), ctx)
            feat = torch.stack(feats, 0)
            reward = model.reward_head.mean(model.reward_head(feat))
            cont = torch.sigmoid(model.cont_head(torch.stack(conts, 0)))
            cont[0] = 1.0
            values = behavior.critic.mean(behavior.critic(feat))
            ret = lambda_returns(reward, values, cont, cfg.discount, cfg.return_lambda)[0]
            out["imagined"].append((disc * reward[1:]).sum(0).reshape(m, samples).numpy())
            out["ret"].append(ret.reshape(m, samples).numpy())
            out["reward1"].append(reward[1].reshape(m, samples).mean(-1).numpy())
        seqs = torch.as_tensor(PlannerAgent(horizon=plan_horizon).sequences)
        plan = search_scores(agent, start, row, tok, seqs)
    return {
        "value": value.numpy(),
        "imagined": np.stack(out["imagined"], 1),
        "ret": np.stack(out["ret"], 1),
        "reward1": np.stack(out["reward1"], 1),
        "plan": plan,
    }


# ---------------------------------------------------------------------------------------------- statistics
def centred_corr(pred: np.ndarray, true: np.ndarray) -> float:
    """Pearson correlation of the per-state centred values ``(m, 3)``: how well ``pred`` ranks the actions
    within a state (a state-blind offset, the same for every action, counts for nothing)."""
    p = pred - pred.mean(1, keepdims=True)
    q = true - true.mean(1, keepdims=True)
    denom = math.sqrt(float((p**2).sum() * (q**2).sum()))
    return float((p * q).sum() / denom) if denom > 0 else float("nan")


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    from scipy.stats import spearmanr

    return float(spearmanr(np.ravel(a), np.ravel(b)).statistic)


def probe_accuracy(x: np.ndarray, y: np.ndarray, train: np.ndarray, kind: str, seed: int) -> float:
    """Test accuracy of a classifier of ``y`` from ``x`` fit on the rows ``train`` (``kind``: linear or mlp)."""
    from sklearn.linear_model import LogisticRegression
    from sklearn.neural_network import MLPClassifier
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    if kind == "linear":
        clf = LogisticRegression(max_iter=2000, C=1.0)
    else:
        clf = MLPClassifier((128, 128), max_iter=1000, early_stopping=True, random_state=seed, alpha=1e-4)
    model = make_pipeline(StandardScaler(), clf)
    model.fit(x[train], y[train])
    return float((model.predict(x[~train]) == y[~train]).mean())


def constant_actions(split: str, phase: str, env_kwargs: dict[str, Any]) -> dict[str, int]:
    """Each task's best constant action on the protocol's episodes (5 a task, seed 0), as ``compenv references``."""
    reports = {
        k: compenv.evaluate(f"constant:{k}", split, phase=phase, episodes=5, seed=0, progress=False, **env_kwargs)
        for k in range(N_ACTIONS)
    }
    return best_constant_actions(reports)["per_task"]


def diagnose(
    run: str | Path,
    *,
    episodes: int = 8,
    probe_states: int = 30,
    samples: int = 8,
    seed: int = 100,
    horizon: int | None = None,
    length: int | None = None,
    progress: bool = True,
    search_horizons: tuple[int, ...] = (1, PLANNER_HORIZON),
) -> dict[str, Any]:
    """Every number of the module docstring, for the train and the unseen (test) tasks of ``run``'s split."""
    torch.set_num_threads(1)
    agent = load_agent(str(run), deterministic=True)
    if agent.family != FAMILY:
        raise ValueError(f"the control diagnosis needs a CompSynth ({FAMILY}) run; {run} is of {agent.family!r}")
    split = agent.train_meta.get("split", "synthetic")
    sp = load_split(split)
    kw = agent.env_kwargs
    process = get_process(kw.get("process_seed", 0), kw.get("process_config"))
    length = length or compenv.make(sp.train[0], **kw).unwrapped.length
    horizon = horizon or agent.cfg.behavior.horizon
    rng = np.random.default_rng(seed)
    result: dict[str, Any] = {
        "run": str(run),
        "step": agent.step,
        "settings": {
            "episodes": episodes,
            "probe_states": probe_states,
            "samples": samples,
            "seed": seed,
            "horizon": horizon,
            "length": length,
            "planner_horizon": PLANNER_HORIZON,
            "search_horizons": list(search_horizons),
            "env": kw,
        },
    }
    for phase, tasks in (("train", list(sp.train)), ("unseen", list(sp.test))):
        say = _say(phase, progress)
        say("best constant actions on the protocol's episodes")
        const_map = constant_actions(split, "train" if phase == "train" else "test", kw)
        const = np.array([const_map[t] for t in tasks])
        say(f"{episodes} greedy episodes on each of {len(tasks)} tasks")
        data = collect(agent, tasks, episodes, seed, length)
        n = len(data["task"])
        plan = planner_scores(process, data["latent"], data["tokens"], PLANNER_HORIZON)
        best = plan.argmax(1)
        c = const[data["task"]]
        # 1. headroom and predictability (all visited states)
        per_task = []
        for i, t in enumerate(tasks):
            sel = data["task"] == i
            b, p = best[sel], plan[sel]
            per_task.append(
                {
                    "task": t,
                    "constant": int(const[i]),
                    "best_differs": float((b != const[i]).mean()),
                    "plan_gap": float((p.max(1) - p[:, const[i]]).mean()),
                    "modal_best": float(np.bincount(b, minlength=N_ACTIONS).max() / len(b)),
                    "agent_return": float(data["returns"][data["episode_task"] == i].mean()),
                }
            )
        train_rows = (data["episode"] % 2) == 0
        onehot = np.eye(len(tasks))[data["task"]]
        feats = _policy_features(agent, data)
        say("classifiers of the best action")
        probes = {
            "task only (per-task majority)": _majority(data["task"], best, train_rows),
            "obs + task, linear": probe_accuracy(np.hstack([data["obs"], onehot]), best, train_rows, "linear", seed),
            "obs x task, linear": probe_accuracy(
                np.hstack([(data["obs"][:, :, None] * onehot[:, None, :]).reshape(n, -1), onehot]),
                best,
                train_rows,
                "linear",
                seed,
            ),
            "obs + task, MLP": probe_accuracy(np.hstack([data["obs"], onehot]), best, train_rows, "mlp", seed),
            "latent + task, MLP": probe_accuracy(np.hstack([data["latent"], onehot]), best, train_rows, "mlp", seed),
            "actor's input, linear": probe_accuracy(feats, best, train_rows, "linear", seed),
            "actor's input, MLP": probe_accuracy(feats, best, train_rows, "mlp", seed),
            "posterior code probabilities + task, MLP": probe_accuracy(
                np.hstack([np.exp(data["logits"]).reshape(n, -1), onehot]), best, train_rows, "mlp", seed
            ),
            "sampled codes (one-hot) + task, MLP": probe_accuracy(
                np.hstack([data["stoch"].reshape(n, -1), onehot]), best, train_rows, "mlp", seed
            ),
            "whole posterior (unmasked) + task, MLP": probe_accuracy(
                np.hstack([data["deter"].reshape(n, -1), np.exp(data["logits"]).reshape(n, -1), onehot]),
                best,
                train_rows,
                "mlp",
                seed,
            ),
        }
        # 2. and 3. on a subsample of the states
        pick = np.concatenate(
            [
                rng.choice(
                    np.flatnonzero(data["task"] == i), min(probe_states, int((data["task"] == i).sum())), replace=False
                )
                for i in range(len(tasks))
            ]
        )
        say("policies on the protocol's episodes (the actor, the model's own search)")
        scores = policy_scores(agent, split, "train" if phase == "train" else "test", search_horizons)
        say(f"true returns of each action then the actor at {len(pick)} states ({samples} samples each)")
        true_q = true_actor_returns(agent, process, data, pick, samples=samples, horizon=horizon, seed=seed)
        say("the model's predictions")
        pred = model_predictions(agent, data, pick, samples, PLANNER_HORIZON, seed)
        r1_true = one_step_rewards(process, data["latent"][pick], data["tokens"][pick])
        q_true, q_img, q_ret = true_q.mean(-1), pred["imagined"].mean(-1), pred["ret"].mean(-1)
        bp, cp = best[pick], c[pick]
        probs = data["probs"]
        actor_arg = probs.argmax(1)
        modal_actor = np.array(
            [np.bincount(actor_arg[data["task"] == i], minlength=N_ACTIONS).argmax() for i in range(len(tasks))]
        )
        adv_img = pred["ret"] - pred["value"][:, None, None]
        task_p = data["task"][pick]
        plan_p = plan[pick]

        def regret(chosen: np.ndarray, plan_p: np.ndarray = plan_p) -> float:
            return float((plan_p.max(1) - plan_p[np.arange(len(plan_p)), chosen]).mean())

        spread_actions = np.abs(q_ret - q_ret.mean(1, keepdims=True)).mean()
        result[phase] = {
            "tasks": len(tasks),
            "states": int(n),
            "probe_states": int(len(pick)),
            "agent_return": float(data["returns"].mean()),
            "policies": scores,
            "headroom": {
                "best_differs_from_constant": float((best != c).mean()),
                "plan_gap_mean": float((plan.max(1) - plan[np.arange(n), c]).mean()),
                "plan_gap_where_differs": float((plan.max(1) - plan[np.arange(n), c])[best != c].mean())
                if (best != c).any()
                else 0.0,
                "true_actor_return_gap": float(
                    (q_true[np.arange(len(pick)), bp] - q_true[np.arange(len(pick)), cp]).mean()
                ),
                "true_actor_return_spread": float(np.abs(q_true - q_true.mean(1, keepdims=True)).mean()),
                "true_actor_return_noise": float(
                    (true_q - true_q.mean(1, keepdims=True)).std(-1).mean() / math.sqrt(samples)
                ),
                "per_task": per_task,
            },
            "predictability": probes,
            "world_model": {
                "argmax_match": {
                    "per-task constant": float((cp == bp).mean()),
                    "one-step reward": float((pred["reward1"].argmax(1) == bp).mean()),
                    "model search (4 steps)": float((pred["plan"].argmax(1) == bp).mean()),
                    "imagined reward sum (H)": float((q_img.argmax(1) == bp).mean()),
                    "true one-step reward": float((r1_true.argmax(1) == bp).mean()),
                    "true actor return (MC)": float((q_true.argmax(1) == bp).mean()),
                },
                "planner_score_regret": {
                    "per-task constant": regret(cp),
                    "one-step reward": regret(pred["reward1"].argmax(1)),
                    "model search (4 steps)": regret(pred["plan"].argmax(1)),
                    "imagined reward sum (H)": regret(q_img.argmax(1)),
                    "advantage (lambda-return - value)": regret(q_ret.argmax(1)),
                    "actor (greedy)": regret(actor_arg[pick]),
                    "true actor return (MC)": regret(q_true.argmax(1)),
                },
                "centred_corr": {
                    "one-step reward vs true": centred_corr(pred["reward1"], r1_true),
                    "model search vs planner score": centred_corr(pred["plan"], plan[pick]),
                    "imagined reward sum vs true actor return": centred_corr(q_img, q_true),
                },
                "pooled_spearman": {
                    "one-step reward vs true": spearman(pred["reward1"], r1_true),
                    "model search vs planner score": spearman(pred["plan"], plan[pick]),
                    "imagined reward sum vs true actor return": spearman(q_img, q_true),
                },
                "spread": {
                    "one-step reward: model / true": _ratio(pred["reward1"], r1_true),
                    "search score: model / true": _ratio(pred["plan"], plan[pick]),
                    "reward sum: model / true": _ratio(q_img, q_true),
                },
            },
            "actor_critic": {
                "actor_prob_std_across_states": float(
                    np.mean([probs[data["task"] == i].std(0).mean() for i in range(len(tasks))])
                ),
                "actor_argmax_not_task_mode": float((actor_arg != modal_actor[data["task"]]).mean()),
                "actor_argmax_is_constant": float((actor_arg == c).mean()),
                "actor_argmax_is_best": float((actor_arg == best).mean()),
                "actor_entropy": float(-(probs * np.log(probs)).sum(1).mean()),
                "advantage_vs_true_centred_corr": centred_corr(q_ret, q_true),
                "advantage_argmax_match": float((q_ret.argmax(1) == bp).mean()),
                "actor_logp_vs_advantage_centred_corr": centred_corr(np.log(probs[pick]), q_ret),
                "actor_logp_vs_true_centred_corr": centred_corr(np.log(probs[pick]), q_true),
                "advantage_spread_across_actions": float(spread_actions),
                "advantage_noise_per_sample": float(pred["ret"].std(-1).mean()),
                "advantage_mean": float(adv_img.mean()),
                "advantage_offset_std_across_states": float(adv_img.mean((1, 2)).std()),
                "advantage_offset_std_within_tasks": float(
                    np.mean([adv_img[task_p == i].mean((1, 2)).std() for i in np.unique(task_p)])
                ),
                "advantage_positive": float((adv_img > 0).mean()),
                "return_scale": float(agent.behavior.returns.scale().mean()),
                **_seen_advantage(agent, adv_img, data["row"][pick]),
            },
        }
    return result


def _seen_advantage(agent: WM3CAgent, adv: np.ndarray, row: np.ndarray) -> dict[str, float]:
    """The advantages ``(m, 3, samples)`` as the actor's loss reads them: divided by the return scale (the
    shared one, or that of each state's task-table ``row``), then with ``advantage_norm: meanstd``
    normalized by the run's statistics (read, not updated); their mean, share above 0 and spread over
    actions per unit of offset."""
    behavior = agent.behavior
    scale = behavior.returns.scale().numpy()
    if scale.ndim:  # per task: the slot of task-table row r is r + 1 (0: no row)
        scale = scale[np.asarray(row) + 1][:, None, None]
    seen = adv / scale
    norm = getattr(behavior, "advantages", None)
    if norm is not None:
        corr = 1.0 / max(float(norm.corr), norm.rate)
        mean = float(norm.mean) * corr
        std = max(math.sqrt(max(float(norm.sqrs) * corr - mean**2, 0.0)), norm.limit)
        seen = (seen - mean) / std
    spread = float(np.abs(seen.mean(-1) - seen.mean((1, 2))[:, None]).mean())
    return {
        "seen_advantage_mean": float(seen.mean()),
        "seen_advantage_positive": float((seen > 0).mean()),
        "seen_advantage_spread_over_abs_offset": spread / float(np.abs(seen.mean((1, 2))).mean()),
    }


def _say(phase: str, progress: bool):
    """A progress line printer for ``phase`` (to stderr), or a no-op."""
    if not progress:
        return lambda msg: None
    return lambda msg: print(f"[{phase}] {msg}", file=sys.stderr, flush=True)


def _policy_features(agent: WM3CAgent, data: dict[str, Any]) -> np.ndarray:
    state = State(*(torch.as_tensor(data[f]) for f in ("deter", "stoch", "logits")))
    with torch.no_grad():
        return Behavior.policy_features(
            agent.model, state, torch.as_tensor(data["row"]), torch.as_tensor(data["tokens"])
        ).numpy()


def _majority(task: np.ndarray, y: np.ndarray, train: np.ndarray) -> float:
    guess = {t: np.bincount(y[train & (task == t)], minlength=N_ACTIONS).argmax() for t in np.unique(task)}
    return float((np.array([guess[t] for t in task[~train]]) == y[~train]).mean())


def _ratio(pred: np.ndarray, true: np.ndarray) -> float:
    p = np.abs(pred - pred.mean(1, keepdims=True)).mean()
    q = np.abs(true - true.mean(1, keepdims=True)).mean()
    return float(p / q) if q > 0 else float("nan")


# ---------------------------------------------------------------------------------------------- report
def format_tables(result: dict[str, Any]) -> str:
    """The numbers of :func:`diagnose` as Markdown tables (train and unseen side by side)."""
    phases = [p for p in ("train", "unseen") if p in result]
    head = "| quantity | " + " | ".join(phases) + " |\n|---|" + "---|" * len(phases)
    lines = [f"run {result['run']} at {result['step']} env steps; settings {json.dumps(result['settings'])}", ""]

    def table(title: str, rows: list[tuple[str, list[Any]]]) -> None:
        lines.extend([f"**{title}**", "", head])
        for name, vals in rows:
            lines.append(f"| {name} | " + " | ".join(_fmt(v) for v in vals) + " |")
        lines.append("")

    def pick(*path: str) -> list[Any]:
        out = []
        for p in phases:
            v = result[p]
            for k in path:
                v = v[k]
            out.append(v)
        return out

    table(
        "the episodes",
        [
            ("states visited", pick("states")),
            ("states probed (2, 3)", pick("probe_states")),
            ("agent's mean return (greedy)", pick("agent_return")),
        ],
    )
    table(
        "normalized score on the protocol's episodes (5 a task, seed 0)",
        [(k, pick("policies", k)) for k in result[phases[0]]["policies"]],
    )
    table(
        "1. headroom: the planner's best action against the task's best constant action",
        [
            ("states where the best action is not the constant", pick("headroom", "best_differs_from_constant")),
            ("planner score gap (4-step reward sum), all states", pick("headroom", "plan_gap_mean")),
            ("  the same, where they differ", pick("headroom", "plan_gap_where_differs")),
            (
                "true return gap after best vs constant, then the actor (H steps)",
                pick("headroom", "true_actor_return_gap"),
            ),
            ("true return: mean |centred| spread over actions", pick("headroom", "true_actor_return_spread")),
            ("  its Monte Carlo standard error (common random numbers)", pick("headroom", "true_actor_return_noise")),
        ],
    )
    table(
        "1. predictability of the best action (test accuracy, held-out episodes)",
        [(k, pick("predictability", k)) for k in result[phases[0]]["predictability"]],
    )
    wm = result[phases[0]]["world_model"]
    table(
        "2. world model: argmax agreement with the planner's best action",
        [(k, pick("world_model", "argmax_match", k)) for k in wm["argmax_match"]],
    )
    table(
        "2. world model: planner-score regret of each chooser's action (4-step reward sum lost to the planner's)",
        [(k, pick("world_model", "planner_score_regret", k)) for k in wm["planner_score_regret"]],
    )
    table(
        "2. world model: correlation of per-state centred values (ranks actions within a state)",
        [(k, pick("world_model", "centred_corr", k)) for k in wm["centred_corr"]],
    )
    table(
        "2. world model: pooled Spearman over (state, action)",
        [(k, pick("world_model", "pooled_spearman", k)) for k in wm["pooled_spearman"]],
    )
    table(
        "2. world model: spread over actions, model / true",
        [(k, pick("world_model", "spread", k)) for k in wm["spread"]],
    )
    table("3. critic and actor", [(k, pick("actor_critic", k)) for k in result[phases[0]]["actor_critic"]])
    lines.append("**1. per task (train)**")
    lines.append("")
    lines.append("| task | constant | best differs | plan gap | modal best | agent return |\n|---|---|---|---|---|---|")
    for row in result.get("train", result[phases[0]])["headroom"]["per_task"]:
        lines.append(
            f"| {row['task']} | {row['constant']} | {_fmt(row['best_differs'])} | {_fmt(row['plan_gap'])} "
            f"| {_fmt(row['modal_best'])} | {_fmt(row['agent_return'])} |"
        )
    return "\n".join(lines)


def _fmt(v: Any) -> str:
    return f"{v:.3f}" if isinstance(v, float) else str(v)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run", help="a `wm3c train` run folder (or checkpoint) on a CompSynth split")
    parser.add_argument("--episodes", type=int, default=8, help="greedy episodes per task (default 8)")
    parser.add_argument("--probe-states", type=int, default=30, help="states per task for parts 2 and 3 (default 30)")
    parser.add_argument("--samples", type=int, default=8, help="rollouts per (state, action) (default 8)")
    parser.add_argument("--seed", type=int, default=100, help="seed of the episodes and rollouts (default 100)")
    parser.add_argument("--horizon", type=int, default=None, help="rollout horizon (default: the run's)")
    parser.add_argument("--out", type=Path, default=None, help="write the numbers as JSON (a new file)")
    args = parser.parse_args(argv)
    for name in ("episodes", "probe_states", "samples"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if args.episodes < 2:
        parser.error(f"--episodes must be >= 2 (the classifiers train on half the episodes), got {args.episodes}")
    if args.out is not None and args.out.exists():
        parser.error(f"--out {args.out} exists; this script writes only new files")
    result = diagnose(
        args.run,
        episodes=args.episodes,
        probe_states=args.probe_states,
        samples=args.samples,
        seed=args.seed,
        horizon=args.horizon,
    )
    print(format_tables(result))
    if args.out is not None:
        from compenv.io import atomic_write_text

        atomic_write_text(args.out, json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
