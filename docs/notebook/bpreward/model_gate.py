"""The final world model's reward prediction and the critic's value on a run's replayed button-press
steps, split by whether the press term paid (reward > 4.5 an agent step): posterior states of each
whole episode (the posterior's modes), the reward head's mean and the critic's mean.

    python model_gate.py RUN [RUN ...]      # `wm3c train` run folders (checkpoint and replay/)
"""

import sys

import numpy as np
import torch
from replayed import PRESS_TERM, button_press_episodes, posterior

from agents.wm3c.agent import load_agent

torch.set_grad_enabled(False)
for run in sys.argv[1:]:
    ag = load_agent(run)
    model, beh = ag.model, ag.behavior
    pred_in, act_in, pred_out, act_out, v_in, v_out = [], [], [], [], [], []
    for d in button_press_episodes(run)[0]:
        post, _, _, _ = posterior(model, d)
        feats, _ = model.features(post, torch.as_tensor([int(d["task"])]), torch.as_tensor(d["tokens"])[None])
        rew = model.reward_head.mean(model.reward_head(feats["reward"]))[0].numpy()
        val = beh.critic.mean(beh.critic(feats["reward"]))[0].numpy()  # what actor and critic read
        r = d["reward"]
        paid = r > PRESS_TERM
        paid[0] = False  # the first step's reward is no step's
        other = ~paid
        other[0] = False
        pred_in += list(rew[paid])
        act_in += list(r[paid])
        v_in += list(val[paid])
        pred_out += list(rew[other])
        act_out += list(r[other])
        v_out += list(val[other])
    corr = np.corrcoef(act_in, pred_in)[0, 1] if len(act_in) > 2 else float("nan")
    print(
        run.rstrip("/").split("/")[-1],
        f"press-term steps {len(act_in)}: reward {np.mean(act_in):.2f} predicted {np.mean(pred_in):.2f} "
        f"(corr {corr:.2f}) value {np.mean(v_in):.1f}",
        f"| other steps {len(act_out)}: reward {np.mean(act_out):.2f} predicted {np.mean(pred_out):.2f} "
        f"value {np.mean(v_out):.1f}",
    )
