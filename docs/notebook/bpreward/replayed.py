"""What this folder's button-press scripts share: a run's replayed button-press episodes, in the
order they were collected, and their posterior states under the run's final checkpoint."""

import glob

import numpy as np
import torch

from agents.wm3c.world_model import State

BUTTON_PRESS = (2, 4)  # the task's (verb, object) token ids
#: an agent step's reward above this was paid by the press term: the near term alone pays at most 2
#: a simulator step, 4 an agent step (two simulator steps)
PRESS_TERM = 4.5


def button_press_episodes(run: str, last: int | None = None) -> tuple[list, int]:
    """The run's replayed button-press episodes (the last ``last`` of them), and how many episodes the
    replay holds in all."""
    eps = [np.load(f) for f in sorted(glob.glob(run + "/replay/*.npz"))]
    bp = [e for e in eps if tuple(e["tokens"]) == BUTTON_PRESS]
    return (bp if last is None else bp[-last:]), len(eps)


def posterior(model, d):
    """Episode ``d``'s posterior states (the posterior's modes) as one sequence ``(1, T, ...)``, flattened
    to ``T`` start states, with the task ids ``(T,)`` and token ids ``(T, 2)`` of those starts."""
    obs = torch.as_tensor(d["obs"])[None]
    first = torch.zeros(1, obs.shape[1])
    first[0, 0] = 1
    tokens = torch.as_tensor(d["tokens"])[None]
    post, _ = model.observe(obs, torch.as_tensor(d["prev_action"])[None], first, tokens, sample=False)
    n = obs.shape[1]
    flat = State(*(getattr(post, f).flatten(0, 1) for f in ("deter", "stoch", "logits")))
    return post, flat, torch.full((n,), int(d["task"]), dtype=torch.long), tokens.repeat(n, 1)
