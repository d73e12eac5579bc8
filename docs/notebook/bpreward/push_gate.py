"""Does a run's world model say that pushing towards the button pays? From the posterior state of
every step of the last ``--episodes`` replayed button-press episodes, one imagined rollout per push:
the actor's mode with its y component (towards the button, +y) set to each of ``--pushes`` for the
first ``--pushed-steps`` imagined steps, then the actor's mode for the rest of the horizon (the
prior's modes throughout); the predicted discounted reward plus the critic's value at the end,
averaged over the start states, per push (and its difference from no push, 0.0).

    python push_gate.py RUN [RUN ...] [--episodes 10] [--pushed-steps 1]
"""

import argparse

import numpy as np
import torch
from replayed import button_press_episodes, posterior

from agents.wm3c.agent import load_agent

parser = argparse.ArgumentParser()
parser.add_argument("runs", nargs="+")
parser.add_argument("--episodes", type=int, default=10)
parser.add_argument("--pushes", type=float, nargs="+", default=[-1.0, -0.5, 0.0, 0.5, 1.0])
parser.add_argument("--pushed-steps", type=int, default=1, help="how many first imagined steps take the push")
args = parser.parse_args()
torch.set_grad_enabled(False)
for run in args.runs:
    ag = load_agent(run)
    model, beh = ag.model, ag.behavior
    cfg = beh.cfg.behavior
    eps = button_press_episodes(run, last=args.episodes)[0]
    totals = {p: [] for p in args.pushes}
    for d in eps:
        _, start, task, tok = posterior(model, d)
        n = len(task)
        ctx = model.context(tok, n)
        z = model.task_vector(task, tok) if beh.cfg.use_task_embedding else None
        for push in args.pushes:
            state, total, disc = start, torch.zeros(n), torch.ones(n)
            for t in range(cfg.horizon):
                feat = model.features(state, task, tok, heads=("reward", "cont"), z=z, penalties=False)[0]
                action = beh.actor.bound(beh.actor.dist(feat["reward"]).mean, cfg.action_bound)
                if t < args.pushed_steps:
                    action = action.clone()
                    action[:, 1] = push
                state = model.img_step(state, action, ctx, sample=False)
                heads = model.features(state, task, tok, heads=("reward", "cont"), z=z, penalties=False)[0]
                total = total + disc * model.reward_head.mean(model.reward_head(heads["reward"]))
                disc = disc * cfg.discount * torch.sigmoid(model.cont_head(heads["cont"])).squeeze(-1)
            total = total + disc * beh.critic.mean(beh.critic(heads["reward"]))
            totals[push].append(total.numpy())
    means = {p: float(np.mean(np.concatenate(v))) for p, v in totals.items()}
    base = means.get(0.0, 0.0)
    pushes = ", ".join(f"{p:+.1f}: {m:.1f} ({m - base:+.2f})" for p, m in means.items())
    print(
        run.rstrip("/").split("/")[-1], f"predicted return by y-push over the first {args.pushed_steps} steps:", pushes
    )
