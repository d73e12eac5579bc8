"""Do a run's imagined rollouts enter button-press's press region? From the posterior state of every
step of the last ``--episodes`` replayed button-press episodes, the behaviour's own imagination (the
actor sampling, as in training, horizon of the config): the share of rollouts whose predicted reward
exceeds 4.5 (the press term; the near term alone pays at most 4 an agent step) at some imagined step,
beside the share of the real steps that earned it.

    python imagine_gate.py RUN [RUN ...] [--episodes 10]
"""

import argparse

import numpy as np
import torch
from replayed import PRESS_TERM, button_press_episodes, posterior

from agents.wm3c.agent import load_agent

parser = argparse.ArgumentParser()
parser.add_argument("runs", nargs="+")
parser.add_argument("--episodes", type=int, default=10)
args = parser.parse_args()
torch.manual_seed(0)
torch.set_grad_enabled(False)
for run in args.runs:
    ag = load_agent(run)
    model, beh = ag.model, ag.behavior
    eps = button_press_episodes(run, last=args.episodes)[0]
    real, imagined, imagined_max = [], [], []
    for d in eps:
        _, flat, task, tokens = posterior(model, d)
        _, _, reward, _ = beh.imagine(model, flat, task, tokens, grad=False)
        peak = reward[1:].max(0).values.numpy()  # (N,) the highest predicted reward along each rollout
        real += list(d["reward"][1:] > PRESS_TERM)
        imagined += list(peak > PRESS_TERM)
        imagined_max += list(peak)
    print(
        run.rstrip("/").split("/")[-1],
        f"last {len(eps)} episodes: real steps with the press term {np.mean(real):.3f};",
        f"imagined rollouts reaching it {np.mean(imagined):.3f}",
        f"(peak predicted reward, median {np.median(imagined_max):.2f})",
    )
