"""Button-press episodes of a run's replay, in the order they were collected: how often a step's reward
is above what the near term alone pays (2 a simulator step, 4 an agent step), i.e. the press term paid.

    python replay_gate.py RUN [RUN ...]      # run folders of `wm3c train` (their replay/ episodes)
"""
import numpy as np, glob, sys
for run in sys.argv[1:]:
    files = sorted(glob.glob(run + "/replay/*.npz"))
    eps = [np.load(f) for f in files]
    bp = [e for e in eps if tuple(e["tokens"]) == (2, 4)]
    n = len(bp); k = max(1, n // 8)
    print(run.split('/')[-1], n, "button-press episodes of", len(eps))
    for i in range(0, n, k):
        c = bp[i:i+k]
        r = np.concatenate([e["reward"][1:] for e in c])
        print(f"  ep {i:3d}-{i+len(c)-1:3d}: mean return {np.mean([e['reward'][1:].sum() for e in c]):7.1f}  steps with r>4.5 {np.mean(r>4.5):.3f}  episodes with any {np.mean([ (e['reward'][1:]>4.5).any() for e in c]):.2f}")
