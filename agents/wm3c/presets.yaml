# WM3C presets. Sizes are per component (see agents/wm3c/config.py). Unknown keys are errors.
# `paper`: the hyperparameter table of the paper (appendix "Hyperparameters", WM3C CNN).
paper:
  deter: 512
  stoch: 16
  classes: 32
  hidden: 512
  units: 512
  layers: 2
  encoder: cnn
  cnn_depth: 48
  image_size: 64
  task_dim: 128
  token_dim: 128
  batch_size: 50
  batch_length: 50
  sparsity_rate: 0.25
  mine_optimize_after: 0
  mine_maximize_after: 10000
  mine_minimize_after: 10000
  steps: 5000000
  lr: 1.0e-4
  # behaviour and online training (the paper's table: actor & critic 3 x 640, train ratio 500,
  # training fill 5000; DreamerV3's horizon, discount, lambda and learning rates)
  actor_layers: 3
  actor_units: 640
  horizon: 15
  train_ratio: 500
  prefill: 5000
  eval_every: 100000
  checkpoint_every: 50000

# `small`: a GPU-friendly fraction of `paper`.
small:
  base: paper
  deter: 256
  stoch: 8
  classes: 16
  hidden: 256
  units: 256
  cnn_depth: 24
  task_dim: 64
  token_dim: 64
  batch_size: 16
  batch_length: 32
  steps: 100000
  sparsity_warmup: 5000
  mine_maximize_after: 2000
  mine_minimize_after: 2000
  mi_anneal_steps: 5000
  actor_layers: 2
  actor_units: 256
  train_ratio: 64
  prefill: 5000
  eval_every: 10000
  checkpoint_every: 10000

# `tiny`: CPU tests and smoke runs (pixels at 16x16).
tiny:
  base: paper
  deter: 16
  stoch: 2
  classes: 4
  hidden: 16
  units: 16
  layers: 1
  cnn_depth: 4
  image_size: 16
  task_dim: 8
  token_dim: 8
  mine_hidden: 16
  batch_size: 4
  batch_length: 8
  steps: 20
  episodes: 24
  eval_episodes: 24
  episode_length: 16
  imagine_horizon: 5
  fit_size: 120
  eval_size: 60
  sparsity_warmup: 10
  mine_maximize_after: 5
  mine_minimize_after: 5
  mi_anneal_steps: 10
  log_every: 5
  checkpoint_every: 10
  lr: 1.0e-3
  actor_layers: 1
  actor_units: 16
  actor_lr: 1.0e-3
  critic_lr: 1.0e-3
  train_ratio: 32
  prefill: 32
  replay_capacity: 20000
  eval_episodes_per_task: 1

# `synthetic`: CompSynth identification (MLP encoder on the 6-dim observations). The choices below
# that depart from `paper` were measured on CompSynth (docs/results.md, "How the preset got here"):
# - obs_normalize whiten: the observations' principal standard deviations span 0.04 to 1.7, and an
#   unweighted reconstruction neglects the latent directions the emission compresses;
# - free_bits 0, rep_scale 10 and kl_rep 0.01: no free information below a threshold, and a
#   reconstruction precise enough to carry the innovation of every component (the posterior is
#   pulled to the prior 10x less than DreamerV3's 0.1; the prior still learns with kl_dyn 0.5);
# - symlog_obs false: the whitened observations already have unit scale, and symlog would only
#   compress their tails (slope 1/3 at two standard deviations), where reconstruction errors then
#   count up to 9x less; off, c2 and c3 gained 0.02-0.03 (runs SL1, SL2);
# - stoch 16 x classes 16: of 8, 16 and 32 classes per variable, 16 gave the best c2 and
#   separation; 16 variables per component instead of 8 raised c2 by about 0.01, and need
#   mine_features state to keep the components apart (runs EE1, FS1);
# - MINE on the one-hot samples and the deterministic states (mine_features state), without
#   s_{t-1} (mine_past false, tau = 0) and at scale 3: on the probabilities the world model hides
#   information in changes the estimators miss, and with s_{t-1} (which reveals the tokens) the
#   "minimize" term saturates;
# - transition_inputs own: each component's transition reads only its own past, so that its
#   deterministic state carries no other component (its block is [h_i, z_i]);
# - lr 3e-4 for 2,600 updates instead of 1e-3 for 1,200: the same data, with the components
#   separated far better and the codes more precise. 2,600 keeps training inside 20 minutes on
#   2 CPU cores (18.5-19.6 minutes with two runs side by side); 3,600 took about 27 (runs SL2).
synthetic:
  base: paper
  encoder: mlp
  deter: 32
  stoch: 16
  classes: 16
  hidden: 64
  units: 128
  layers: 2
  task_dim: 16
  token_dim: 16
  transition_inputs: own
  obs_normalize: whiten
  symlog_obs: false
  free_bits: 0.0
  rep_scale: 10.0
  kl_rep: 0.01
  mi_scale: 3.0
  mine_hidden: 64
  mine_lr: 1.0e-3
  mine_updates: 3
  mine_past: false
  mine_features: state
  batch_size: 32
  batch_length: 32
  lr: 3.0e-4
  steps: 2600
  episodes: 480
  eval_episodes: 96
  episode_length: 50
  imagine_horizon: 15
  sparsity_warmup: 1500
  mine_maximize_after: 500
  mine_minimize_after: 500
  mi_anneal_steps: 1000
  log_every: 25
  checkpoint_every: 500

# `control`: CompSynth as a control task (wm3c train --split synthetic): the 24 train tasks side by
# side, MLP encoder on the 6-dim observations, a small latent and actor-critic for this CPU.
control:
  base: paper
  encoder: mlp
  deter: 32
  stoch: 4
  classes: 8
  hidden: 64
  units: 64
  layers: 1
  task_dim: 8
  token_dim: 8
  mine_hidden: 32
  actor_layers: 2
  actor_units: 64
  batch_size: 16
  batch_length: 32
  lr: 3.0e-4
  actor_lr: 1.0e-4
  critic_lr: 1.0e-4
  train_ratio: 64
  imag_starts: 256
  prefill: 2400
  steps: 60000
  sparsity_warmup: 2000
  mine_maximize_after: 1000
  mine_minimize_after: 1000
  mi_anneal_steps: 1000
  replay_capacity: 200000
  eval_every: 12000
  eval_episodes_per_task: 5
  checkpoint_every: 12000
  log_every: 1200

# `state`: Meta-World from the 39-float state vector on this CPU (wm3c train --env obs_mode=state),
# a few train tasks at once: MLP encoder, a small latent and actor-critic.
state:
  base: paper
  encoder: mlp
  deter: 64
  stoch: 8
  classes: 8
  hidden: 128
  units: 128
  layers: 2
  task_dim: 16
  token_dim: 16
  mine_hidden: 64
  actor_layers: 2
  actor_units: 128
  batch_size: 16
  batch_length: 32
  lr: 3.0e-4
  actor_lr: 1.0e-4
  critic_lr: 1.0e-4
  train_ratio: 64
  imag_starts: 256
  prefill: 2000
  steps: 40000
  sparsity_warmup: 2000
  mine_maximize_after: 1000
  mine_minimize_after: 1000
  mi_anneal_steps: 1000
  replay_capacity: 500000
  eval_every: 4000
  eval_episodes_per_task: 5
  checkpoint_every: 4000
  log_every: 1000
