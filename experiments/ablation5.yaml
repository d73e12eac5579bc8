# The paper's ablation (appendix "Ablation Study", the smaller of its two scales): 5 of the 18 train
# tasks (push, faucet-open, handle-pull, door-lock, drawer-open) trained together for 1M env steps,
# WM3C against WM3C without the mutual-information constraints, without the decoding masks,
# without both, WM3C MAE (the masked-autoencoder visual module, preset paper-mae) and the
# DreamerV3-like baseline; 3 seeds. A training-only comparison: the paper reports training success
# on the 5 tasks (no adaptation).
#   compenv experiment ablation5 --out results/ablation5
name: ablation5
description: >-
  The 5-task ablation: which of WM3C's parts (mutual-information constraints, decoding masks, the MAE)
  make its sample efficiency; 5 train tasks, 1M env steps, 3 seeds, training curves only.
split: wm3c
train_tasks: [push, faucet-open, handle-pull, door-lock, drawer-open]
seeds: [1, 2, 3]
train:
  steps: 1000000
  eval_every: 50000
  eval_episodes: 10
resources:
  train: {cpus: 4, gpus: 1}
retries: 3
agents:
  wm3c:
    kind: wm3c
    preset: paper
  wm3c-no-mi:
    kind: wm3c
    preset: paper
    set: {mutual_information: false}
  wm3c-no-masks:
    kind: wm3c
    preset: paper
    set: {masks: false}
  wm3c-mae:
    kind: wm3c
    preset: paper-mae
  wm3c-no-mi-no-masks:
    kind: wm3c
    preset: paper
    set: {mutual_information: false, masks: false}
  dreamerv3:
    kind: wm3c
    preset: paper
    set: {factorized: false}
