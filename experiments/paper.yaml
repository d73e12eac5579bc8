# The paper's Meta-World experiment (figures 4 and 5): WM3C, its DreamerV3-like ablation and MT-SAC
# trained on the 18 train tasks of the wm3c split for 5M env steps (all tasks together), then each
# adapted to each of the 9 test tasks for 250k env steps (WM3C: the dynamics part only; the
# baselines: every parameter), 3 seeds, 10 evaluation episodes per point. GPU scale:
#   compenv experiment paper --out results/paper                  # one machine with GPUs
#   compenv experiment paper --out /shared/paper --address auto   # a running Ray cluster
# The paper: "trained ... for 5M environment steps in total in a multi-task online learning way",
# "fine-tune all the pretrained models ... for 250K steps separately for each test task"
# (appendix, Training and Adaptation Details); 4 x RTX 3090, 8 days per 5M run.
name: paper
description: >-
  The paper's comparison on Meta-World pixels (64x64): WM3C vs the DreamerV3-like ablation vs MT-SAC,
  18 train tasks x 5M env steps, each of the 9 test tasks (7 recombination, 2 novel) adapted for 250k
  env steps, 3 seeds, 10 evaluation episodes per point.
split: wm3c
seeds: [1, 2, 3]
train:
  steps: 5000000
  eval_every: 100000
  eval_episodes: 10
adapt:
  budgets: [0, 10000, 50000, 100000, 250000]
  episodes: 10
resources:
  train: {cpus: 4, gpus: 1}       # one GPU per training run (27 env workers render on the CPUs)
  adapt: {cpus: 2, gpus: 0.25}    # four adaptations share a GPU
retries: 3
agents:
  wm3c:
    kind: wm3c
    preset: paper
    adapt: dynamics
  dreamerv3:
    kind: wm3c
    preset: paper
    set: {factorized: false}
    adapt: full
  mtsac:
    kind: mtsac
    preset: paper
    adapt: full
