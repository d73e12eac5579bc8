# MT-SAC presets. `mtsac train --preset NAME --set key=value`; every key is a field of
# agents.mtsac.config.MTSACConfig (an unknown key is an error).

# The paper's setting (appendix "Experiment Settings"): 5M environment steps over the 18 train
# tasks at 64x64 pixels. The paper's MT-SAC is RL-Visual-Continuous-Control's pixel SAC with a
# task-language embedding and CARE's Meta-World hyperparameters; its exact values are not given, so
# these follow pixel SAC (SAC-AE/DrQ: 4 conv layers of 32 filters, 50 features, lr 3e-4, critic
# tau 0.01, initial temperature 0.1, 1024-wide hidden layers) and multi-task SAC (one update per
# step of every task, one temperature per task, 1M replay). Batch 1024 (about 57 per task).
paper:
  size: 64
  steps: 5000000
  buffer_size: 1000000
  batch_size: 1024
  learning_starts: 18000
  hidden: [1024, 1024]
  encoder: {channels: 32, layers: 4, features_dim: 50, token_dim: 16}
  aug_pad: 4
  eval_every: 100000
  eval_episodes: 1
  final_eval_episodes: 10
  checkpoint_every: 100000
  save_replay: false   # 12 GB of frames; a resumed paper run refills its replay
  adapt_learning_starts: 1000
  adapt_buffer_size: 250000

# A CPU-sized run: same architecture, smaller networks and batch, 64x64.
small:
  base: paper
  steps: 200000
  buffer_size: 100000
  batch_size: 128
  learning_starts: 3600
  hidden: [256, 256]
  encoder: {channels: 32, layers: 4, features_dim: 50, token_dim: 16}
  eval_every: 50000
  checkpoint_every: 20000
  log_every: 1000
  save_replay: true
  adapt_buffer_size: 50000

# For tests and smoke runs: 2 train tasks, 32x32 pixels, tiny networks, a few hundred steps.
tiny:
  base: small
  train_tasks: [button-press, door-close]
  test_tasks: [door-open]
  size: 32
  steps: 400
  buffer_size: 2000
  batch_size: 16
  learning_starts: 100
  hidden: [32, 32]
  encoder: {channels: 8, layers: 2, features_dim: 16, token_dim: 8}
  aug_pad: 2
  log_every: 50
  eval_every: 0
  eval_episodes: 1
  final_eval_episodes: 1
  checkpoint_every: 200
  adapt_learning_starts: 20
  adapt_buffer_size: 1000

# Meta-World from the 39-float state vector on this CPU (beside WM3C's `state` preset: 40k env
# steps over the tasks, evaluation every 4k with 5 episodes per task). SB3 SAC's defaults for
# vector observations (2 x 256 MLPs on the state, lr 3e-4, tau 0.005, initial temperature 1,
# batch 256, one gradient step per env step), the state passed as it is beside the token
# embedding, one temperature per task; nothing is rendered.
state:
  base: paper
  obs_mode: state
  train_tasks: [button-press, door-close]
  steps: 40000
  buffer_size: 100000   # more than the run's steps: nothing is evicted (as with SB3's 1M)
  batch_size: 256
  learning_starts: 2000
  train_freq: 1
  gradient_steps: -1   # one per env step: one per task at each vector step
  lr: 3.0e-4
  alpha_lr: 3.0e-4
  init_temperature: 1.0
  tau: 0.005
  gamma: 0.99
  hidden: [256, 256]
  encoder: {state_layers: [], token_dim: 16}
  aug_pad: 0
  torch_threads: 1
  log_every: 1000
  eval_every: 4000
  eval_episodes: 5
  final_eval_episodes: 10
  checkpoint_every: 4000
  save_replay: true
  adapt_learning_starts: 1000
  adapt_buffer_size: 250000
