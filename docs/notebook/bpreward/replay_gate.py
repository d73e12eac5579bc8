"""Button-press episodes of a run's replay, in the order they were collected: how often a step's reward
is above what the near term alone pays (2 a simulator step, 4 an agent step), i.e. the press term paid.

    python replay_gate.py RUN [RUN ...]      # run folders of `wm3c train` (their replay/ episodes)
"""

import sys

import numpy as np
from replayed import PRESS_TERM, button_press_episodes

for run in sys.argv[1:]:
    bp, total = button_press_episodes(run)
    n = len(bp)
    k = max(1, n // 8)
    print(run.split("/")[-1], n, "button-press episodes of", total)
    for i in range(0, n, k):
        c = bp[i : i + k]
        r = np.concatenate([e["reward"][1:] for e in c])
        ret = np.mean([e["reward"][1:].sum() for e in c])
        any_paid = np.mean([(e["reward"][1:] > PRESS_TERM).any() for e in c])
        print(
            f"  ep {i:3d}-{i + len(c) - 1:3d}: mean return {ret:7.1f}  steps with r>{PRESS_TERM} "
            f"{np.mean(r > PRESS_TERM):.3f}  episodes with any {any_paid:.2f}"
        )
