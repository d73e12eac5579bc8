# The paper's design at a scale a 2-core CPU finishes in hours (see docs/experiments.md for the
# measured per-job times): Meta-World from the 39-float state, 3 train tasks, 2 recombination test
# tasks and 1 novel one, short budgets; the same three agents, the same protocol, 3 seeds.
#   compenv experiment cpu --out results/cpu
# The test tasks keep their kinds with these train tasks: door-open (open from drawer-open, door
# from door-close) and drawer-close (close, drawer) are recombinations of seen tokens;
# coffee-button has the seen verb press (button-press) and the novel object coffee-button.
name: cpu
description: >-
  WM3C vs the DreamerV3-like ablation vs MT-SAC from Meta-World states on a 2-core CPU: 3 train
  tasks x 15k env steps, 3 test tasks (2 recombination, 1 novel) adapted for 5k env steps, 3 seeds.
split: wm3c
train_tasks: [button-press, door-close, drawer-open]
test_tasks: [door-open, drawer-close, coffee-button]
env: {obs_mode: state}
seeds: [1, 2, 3]
train:
  steps: 15000
  eval_every: 5000
  eval_episodes: 5
adapt:
  budgets: [0, 2500, 5000]
  episodes: 10
resources:
  train: {cpus: 1, gpus: 0}
  adapt: {cpus: 1, gpus: 0}
retries: 2
agents:
  wm3c:
    kind: wm3c
    preset: state
    adapt: dynamics
  dreamerv3:
    kind: wm3c
    preset: state
    set: {factorized: false}
    adapt: full
  mtsac:
    kind: mtsac
    preset: state
    adapt: full
