"""Do a run's imagined rollouts enter button-press's press region? From the posterior state of every
step of the last ``--episodes`` replayed button-press episodes, the behaviour's own imagination (the
actor sampling, as in training, horizon of the config): the share of rollouts whose predicted reward
exceeds 4.5 (the press term; the near term alone pays at most 4 an agent step) at some imagined step,
beside the share of the real steps that earned it.

    python imagine_gate.py RUN [RUN ...] [--episodes 10]
"""
import argparse
import glob

import numpy as np
import torch

from agents.wm3c.agent import load_agent
from agents.wm3c.world_model import State

parser = argparse.ArgumentParser()
parser.add_argument("runs", nargs="+")
parser.add_argument("--episodes", type=int, default=10)
args = parser.parse_args()
torch.manual_seed(0)
torch.set_grad_enabled(False)
for run in args.runs:
    ag = load_agent(run)
    model, beh = ag.model, ag.behavior
    eps = [np.load(f) for f in sorted(glob.glob(run + "/replay/*.npz"))]
    eps = [e for e in eps if tuple(e["tokens"]) == (2, 4)][-args.episodes :]
    real, imagined, imagined_max = [], [], []
    for d in eps:
        obs = torch.as_tensor(d["obs"])[None]
        first = torch.zeros(1, obs.shape[1])
        first[0, 0] = 1
        tokens = torch.as_tensor(d["tokens"])[None]
        post, _ = model.observe(obs, torch.as_tensor(d["prev_action"])[None], first, tokens, sample=False)
        n = obs.shape[1]
        flat = State(*(getattr(post, f).flatten(0, 1) for f in ("deter", "stoch", "logits")))
        task = torch.full((n,), int(d["task"]), dtype=torch.long)
        _, _, reward, _ = beh.imagine(model, flat, task, tokens.repeat(n, 1), grad=False)
        peak = reward[1:].max(0).values.numpy()  # (N,) the highest predicted reward along each rollout
        real += list(d["reward"][1:] > 4.5)
        imagined += list(peak > 4.5)
        imagined_max += list(peak)
    print(
        run.rstrip("/").split("/")[-1],
        f"last {len(eps)} episodes: real steps with the press term {np.mean(real):.3f};",
        f"imagined rollouts reaching it {np.mean(imagined):.3f} (peak predicted reward, median {np.median(imagined_max):.2f})",
    )
