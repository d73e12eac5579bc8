# The `cpu` design at a budget where the agents learn their train tasks: Meta-World from the 39-float
# state, the same 3 train tasks trained together for 300k env steps (100k a task), the same 3 test
# tasks (door-open and drawer-close: recombinations; coffee-button: novel) adapted for up to 20k env
# steps each, 5 seeds; WM3C and its DreamerV3-like ablation compiled. About 75 hours of one core for
# the training jobs on this 2-core CPU (WM3C about 15 env steps/s, MT-SAC 25-45), resumed across
# sessions by running the same command again.
#   compenv experiment cpu-300k --out results/cpu-300k --cpus 1
name: cpu-300k
description: >-
  WM3C vs MT-SAC vs the DreamerV3-like ablation from Meta-World states: 3 train tasks x 100k env
  steps (300k in all), 3 test tasks (2 recombination, 1 novel) adapted for 5k and 20k env steps, 5 seeds.
split: wm3c
train_tasks: [button-press, door-close, drawer-open]
test_tasks: [door-open, drawer-close, coffee-button]
env: {obs_mode: state}
seeds: [28, 29, 30, 31, 32]
train:
  steps: 300000
  eval_every: 10000
  eval_episodes: 5
adapt:
  budgets: [0, 5000, 20000]
  episodes: 10
resources:
  train: {cpus: 1, gpus: 0}
  adapt: {cpus: 1, gpus: 0}
retries: 2
agents:
  wm3c:
    kind: wm3c
    preset: state
    set: {checkpoint_every: 5000}
    compile: on
    adapt: dynamics
  mtsac:
    kind: mtsac
    preset: state
    set: {buffer_size: 300000, checkpoint_every: 5000}  # the replay holds the whole run
    adapt: full
  dreamerv3:
    kind: wm3c
    preset: state
    set: {factorized: false, checkpoint_every: 5000}
    compile: on
    adapt: full
