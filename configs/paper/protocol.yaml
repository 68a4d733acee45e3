# The paper's protocol (for a GPU): 10 DAgger rounds x 50 epochs, steering-only
# classification into 20 buckets while the expert's speed loop holds the pedals,
# L2 regularisation during DAgger, Xavier initialisation.
# python -m dagger_lightning fit --config configs/paper/protocol.yaml --config configs/models/recurrent.yaml
# Regularisation variants of its Table 1: --config configs/paper/weight_decay.yaml / dropout.yaml
model:
  class_path: dagger_lightning.models.FeedForwardPolicy
  init_args:
    action_mode: steering-only
    steering_buckets: 20
    input_size: 96
    init: xavier
    steering_decode: argmax  # the paper acts on the most likely bucket (the 3-seed sweep's runs did)
    lr: 0.001
    weight_decay: 0.0
data:
  batch_size: 64
  num_workers: 4
dagger:
  rounds: 10
  epochs_per_round: 50
  episodes_per_round: 10
  validation_episodes: 20
  beta: first-round-only
  num_envs: 8
trainer:
  default_root_dir: runs/paper
  accelerator: auto
  devices: auto
  logger:
    class_path: lightning.pytorch.loggers.WandbLogger
    init_args:
      project: dagger_lightning
      name: paper
      offline: true
