# WM3C presets, by section (model, loss, sparsity, mine, optim, behavior, run, offline: see
# agents/wm3c/config.py). Sizes are per component. Unknown keys are errors. `base: NAME` starts from
# another preset, merged section by section (a preset's `model:` keys update its base's `model:`).

# `paper`: the hyperparameter table of the paper (appendix "Hyperparameters", WM3C CNN).
# Behaviour and online training follow the paper's table too (actor & critic 3 x 640, train ratio
# 500, training fill 5000), with DreamerV3's horizon, discount, lambda and learning rates.
paper:
  model:
    deter: 512
    stoch: 16
    classes: 32
    hidden: 512
    units: 512
    layers: 2
    cnn_depth: 48
    image_size: 64
    task_dim: 128
    token_dim: 128
  sparsity:
    sparsity_rate: 0.25
    # not in the paper: gates that start at the edge (|h| + 0 > 0, all open) and move at their own
    # Adam lr, so that the closed fraction follows the threshold (masks.py; docs/wm3c.md, "Masks")
    gate_init: 0.0
    gate_lr: 1.0e-3
  mine:
    mine_optimize_after: 0
    mine_maximize_after: 10000
    mine_minimize_after: 10000
  optim:
    batch_size: 50
    batch_length: 50
    lr: 1.0e-4
  behavior:
    actor_layers: 3
    actor_units: 640
    horizon: 15
  run:
    steps: 5000000
    train_ratio: 500
    prefill: 5000
    eval_every: 100000
    checkpoint_every: 50000

# `small`: a GPU-friendly fraction of `paper`.
small:
  base: paper
  model:
    deter: 256
    stoch: 8
    classes: 16
    hidden: 256
    units: 256
    cnn_depth: 24
    task_dim: 64
    token_dim: 64
  sparsity:
    sparsity_warmup: 5000
  mine:
    mine_maximize_after: 2000
    mine_minimize_after: 2000
    mi_anneal_steps: 5000
  optim:
    batch_size: 16
    batch_length: 32
  behavior:
    actor_layers: 2
    actor_units: 256
  run:
    steps: 100000
    train_ratio: 64
    prefill: 5000
    eval_every: 10000
    checkpoint_every: 10000

# `tiny`: CPU tests and smoke runs (pixels at 16x16).
tiny:
  base: paper
  model:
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
  sparsity:
    sparsity_warmup: 10
  mine:
    mine_hidden: 16
    mine_maximize_after: 5
    mine_minimize_after: 5
    mi_anneal_steps: 10
  optim:
    batch_size: 4
    batch_length: 8
    lr: 1.0e-3
  behavior:
    actor_layers: 1
    actor_units: 16
    actor_lr: 1.0e-3
    critic_lr: 1.0e-3
  run:
    steps: 20
    log_every: 5
    checkpoint_every: 10
    train_ratio: 8  # one update per 4 env steps at batch 4 x 8: the machinery, not learning
    prefill: 32
    replay_capacity: 20000
    eval_episodes_per_task: 1
  offline:
    episodes: 24
    eval_episodes: 24
    episode_length: 16
    imagine_horizon: 5
    fit_size: 120
    eval_size: 60

# `paper-mae`: WM3C MAE, the paper's table "MAE and ViT hyperparameters for WM3C MAE in Meta-world"
# (the model keys' defaults, named here): everything else as `paper` (WM3C CNN). The MAE's optimizer
# follows Masked World Models (MWM 8394788 configs.yaml:60). Pixels only, 64x64.
paper-mae:
  base: paper
  model:
    encoder: mae
    image_size: 64
    mae_patch: 8
    mae_dim: 256
    mae_depth: 4
    mae_heads: 4
    mae_mask_ratio: 0.75
    mae_decoder_dim: 256
    mae_decoder_depth: 3
    mae_decoder_heads: 4
    mae_early_conv: true
    vit_dim: 128
    vit_depth: 2
    vit_heads: 4
    vit_decoder_depth: 2
  optim:
    mae_lr: 3.0e-4
    mae_warmup: 2500
    mae_pretrain_updates: 5000  # MWM configs.yaml:20
    mae_batch: 1024  # MWM's Meta-World MAE batch, 32 x 32 frames (configs.yaml:28)
    mae_batch_length: 32  # as 32 windows of 32 steps (configs.yaml:28)

# `small-mae`: `small` with the MAE at half the widths and depths of `paper-mae` (64x64 pixels).
small-mae:
  base: small
  model:
    encoder: mae
    image_size: 64
    mae_patch: 8
    mae_dim: 128
    mae_depth: 2
    mae_heads: 4
    mae_decoder_dim: 128
    mae_decoder_depth: 2
    mae_decoder_heads: 4
    vit_dim: 64
    vit_depth: 1
    vit_heads: 4
    vit_decoder_depth: 1
  optim:
    mae_warmup: 500  # MWM's schedules / 5: warmup 2500, MAE-only updates 5000
    mae_pretrain_updates: 1000
    mae_batch: 256  # MWM's MAE batch at its ratio to the world model's (1024 : 50 x 50) of small's 16 x 32

# `tiny-mae`: CPU tests and smoke runs of the MAE variant (`tiny`, pixels at 16x16: --env size=16),
# patches of 4 (a 4x4 grid, 4 of 16 patches kept).
tiny-mae:
  base: tiny
  model:
    encoder: mae
    image_size: 16
    mae_patch: 4
    mae_dim: 32
    mae_depth: 1
    mae_heads: 2
    mae_decoder_dim: 32
    mae_decoder_depth: 1
    mae_decoder_heads: 2
    vit_dim: 16
    vit_depth: 1
    vit_heads: 2
    vit_decoder_depth: 1
  optim:
    mae_lr: 1.0e-3
    mae_warmup: 0

# `synthetic`: CompSynth identification (MLP encoder on the 6-dim observations). Why each value departs
# from `paper`, with the runs that chose it: docs/results.md, "Findings behind the WM3C config and presets".
synthetic:
  base: paper
  model:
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
    symlog_obs: false
  loss:
    free_bits: 0.0
    rep_scale: 10.0
    kl_rep: 0.01
    mi_scale: 3.0
  sparsity:
    sparsity_warmup: 1500
  mine:
    mine_hidden: 64
    mine_lr: 1.0e-3
    mine_updates: 3
    mine_past: false
    mine_features: state
    mine_max_input: stoch  # the max estimators read the codes, not h_i (which holds the token): docs/results.md
    mine_maximize_after: 500
    mine_minimize_after: 500
    mi_anneal_steps: 1000
  optim:
    batch_size: 32
    batch_length: 32
    lr: 3.0e-4
  run:
    steps: 2600
    log_every: 25
    checkpoint_every: 500
  offline:
    obs_normalize: whiten
    episodes: 480
    eval_episodes: 96
    episode_length: 50
    imagine_horizon: 15

# `control`: CompSynth as a control task (wm3c train --split synthetic): the 24 train tasks side by
# side, MLP encoder on the 6-dim observations, a small latent and actor-critic for this CPU.
control:
  base: paper
  model:
    encoder: mlp
    deter: 32
    stoch: 4
    classes: 8
    hidden: 64
    units: 64
    layers: 1
    task_dim: 8
    token_dim: 8
  sparsity:
    sparsity_warmup: 2000
  mine:
    mine_hidden: 32
    mine_maximize_after: 1000
    mine_minimize_after: 1000
    mi_anneal_steps: 1000
  optim:
    batch_size: 16
    batch_length: 32
    lr: 3.0e-4
  behavior:
    actor_layers: 2
    actor_units: 64
    actor_lr: 1.0e-4
    critic_lr: 1.0e-4
    imag_starts: 256
  run:
    train_ratio: 64
    prefill: 2400
    steps: 60000
    replay_capacity: 200000
    eval_every: 12000
    eval_episodes_per_task: 5
    checkpoint_every: 12000
    log_every: 1200

# `state`: Meta-World from the 39-float state vector on this CPU (wm3c train --env obs_mode=state),
# a few train tasks at once: MLP encoder, a small latent and actor-critic. Box actions learn through
# the model (actor_grad auto: dynamics for Box, reinforce for Discrete), with the reference's rescaled
# action bound, stop-gradient actor input, actor and critic Adam (eps 1e-5, clip 100) and learned
# initial state, and a 10x entropy bonus (the keys: docs/wm3c.md, "The agent").
state:
  base: paper
  model:
    encoder: mlp
    initial_state: learned
    deter: 64
    stoch: 8
    classes: 8
    hidden: 128
    units: 128
    layers: 2
    task_dim: 16
    token_dim: 16
  sparsity:
    sparsity_warmup: 2000
  mine:
    mine_hidden: 64
    mine_maximize_after: 1000
    mine_minimize_after: 1000
    mi_anneal_steps: 1000
  optim:
    batch_size: 16
    batch_length: 32
    lr: 3.0e-4
  behavior:
    actor_layers: 2
    actor_units: 128
    actor_lr: 1.0e-4
    critic_lr: 1.0e-4
    imag_starts: 256
    actor_grad: auto
    actor_entropy: 3.0e-3
    action_bound: rescale
    actor_detach_input: true
    behavior_eps: 1.0e-5
    behavior_grad_clip: 100
  run:
    train_ratio: 64
    prefill: 2000
    steps: 40000
    replay_capacity: 500000
    eval_every: 4000
    eval_episodes_per_task: 5
    checkpoint_every: 4000
    log_every: 1000
