# A smoke experiment: two agents x two seeds, tiny budgets on CompSynth (about a minute on 2 CPUs).
# compenv experiment smoke --out results/smoke
name: smoke
description: >-
  WM3C (tiny) and its DreamerV3-like ablation on two CompSynth train tasks, adapted to one
  recombination test task. Checks the machinery, not the agents.
split: synthetic
train_tasks: [synth-002, synth-011]
test_tasks: [synth-012]
seeds: [1, 2]
train:
  steps: 200
  eval_every: 100
  eval_episodes: 2
adapt:
  budgets: [0, 50]
  episodes: 2
resources:
  train: {cpus: 1, gpus: 0}
  adapt: {cpus: 1, gpus: 0}
retries: 2
agents:
  wm3c:
    kind: wm3c
    preset: tiny
    set: {encoder: mlp, log_every: 50, checkpoint_every: 100}
    adapt: dynamics
  dreamerv3:
    kind: wm3c
    preset: tiny
    set: {encoder: mlp, log_every: 50, checkpoint_every: 100, factorized: false}
    adapt: full
