"""The final world model's reward prediction and the critic's value on a run's replayed button-press
steps, split by whether the press term paid (reward > 4.5 an agent step): posterior states of each
whole episode (the posterior's modes), the reward head's mean and the critic's mean.

    python model_gate.py RUN [RUN ...]      # `wm3c train` run folders (checkpoint and replay/)
"""
import glob, sys
import numpy as np, torch
from agents.wm3c.agent import load_agent
torch.set_grad_enabled(False)
for run in sys.argv[1:]:
    ag = load_agent(run)
    model, beh = ag.model, ag.behavior
    files = sorted(glob.glob(run + "/replay/*.npz"))
    pred_in, act_in, pred_out, act_out, v_in, v_out = [], [], [], [], [], []
    for f in files:
        d = np.load(f)
        if tuple(d["tokens"]) != (2, 4):
            continue
        obs = torch.as_tensor(d["obs"])[None]
        pa = torch.as_tensor(d["prev_action"])[None]
        first = torch.zeros(1, obs.shape[1]); first[0, 0] = 1
        tokens = torch.as_tensor(d["tokens"])[None]
        task = torch.as_tensor([int(d["task"])])
        post, _ = model.observe(obs, pa, first, tokens, sample=False)
        feats, _ = model.features(post, task, tokens)
        rew = model.reward_head.mean(model.reward_head(feats["reward"]))[0].numpy()
        val = beh.critic.mean(beh.critic(feats["reward"]))[0].numpy()  # what actor and critic read
        r = d["reward"]
        m = r > 4.5
        m[0] = False
        pred_in += list(rew[m]); act_in += list(r[m]); v_in += list(val[m])
        o = ~m; o[0] = False
        pred_out += list(rew[o]); act_out += list(r[o]); v_out += list(val[o])
    corr = np.corrcoef(act_in, pred_in)[0, 1] if len(act_in) > 2 else float("nan")
    print(
        run.rstrip("/").split("/")[-1],
        f"press-term steps {len(act_in)}: reward {np.mean(act_in):.2f} predicted {np.mean(pred_in):.2f} "
        f"(corr {corr:.2f}) value {np.mean(v_in):.1f}",
        f"| other steps {len(act_out)}: reward {np.mean(act_out):.2f} predicted {np.mean(pred_out):.2f} "
        f"value {np.mean(v_out):.1f}",
    )
