# The paper's protocol scaled to finish on a 2-core CPU (`sweep --quick`, about an hour
# for all 13 runs): steering-only classification into 20 buckets with the expert's
# speed loop on the pedals, beta = 1 in round 0 and 0 after (the paper's pi_i),
# Xavier init; 4 rounds x 3 epochs, 5 episodes of at most 600 steps per round,
# 48x48 input (docs/design.md: no loss in driving, 3x faster than 96).
model:
  class_path: dagger_lightning.models.FeedForwardPolicy
  init_args:
    action_mode: steering-only
    steering_buckets: 20
    input_size: 48
    init: xavier
    steering_decode: argmax  # the paper acts on the most likely bucket (the 3-seed sweep's runs did)
    lr: 0.001
    weight_decay: 0.0
data:
  batch_size: 64
  val_every: 5  # 1 episode in 5 held out: round 0 already has a validation episode
dagger:
  rounds: 4
  epochs_per_round: 3
  episodes_per_round: 5
  max_episode_steps: 600
  validation_episodes: 3
  beta: first-round-only
  num_envs: 2
  log_video: false
trainer:
  default_root_dir: runs/paper-quick
  accelerator: cpu
  devices: 1
  log_every_n_steps: 20
  enable_progress_bar: false
  logger:
    class_path: lightning.pytorch.loggers.WandbLogger
    init_args:
      project: dagger_lightning
      name: paper-quick
      offline: true
