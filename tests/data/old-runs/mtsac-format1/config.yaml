split: wm3c
train_tasks:
- button-press
- door-close
test_tasks:
- door-open
obs_mode: state
size: 32
action_repeat: 2
vectorization_mode: sync
steps: 200
buffer_size: 2000
batch_size: 16
learning_starts: 50
train_freq: 1
gradient_steps: 1
lr: 0.0003
alpha_lr: 0.0001
init_temperature: 0.1
per_task_temperature: true
gamma: 0.99
tau: 0.01
hidden:
- 32
- 32
encoder:
  channels: 8
  layers: 2
  features_dim: 16
  state_layers: []
  token_dim: 8
aug_pad: 2
seed: 0
eval_seed: 0
torch_threads: 1
log_every: 50
eval_every: 0
eval_episodes: 1
final_eval_episodes: 1
checkpoint_every: 200
save_replay: false
adapt_learning_starts: 20
adapt_buffer_size: 1000
