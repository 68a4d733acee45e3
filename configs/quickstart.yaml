# The README's main job: DAgger on CarRacing on 2 CPU cores in under 15 minutes.
# python -m dagger_lightning fit --config configs/quickstart.yaml
# Measured (2 cores, 2026-12-13): fit + evaluate 12m28s, best checkpoint 917.7 +- 11.1
# (min 878.4, 19/20 laps) over test seeds 1000-1019; validation return 918-924 from round 1 on.
# Again (2026-12-14, seed 0, the same fit and `evaluate --episodes 40 --seed 1000`): 877.6 +- 148.0
# (min 260.6, 36/40 laps) over test seeds 1000-1039; validation 923-925 from round 2 on. Seed 1
# (--dagger.seed 1): 919.5 +- 11.7 (min 888.8, 36/40 laps). Seed 2 (2026-12-16): 883.6 +- 108.6
# (min 443.9, 32/40 laps). Over seeds 0-2: 893.6 +- 22.6 (std of the three means).
# All of these read steering as argmax; the default since 2026-12-16 is steering_decode: expected,
# not yet re-measured here (seed 2's weights read that way: docs/design.md, dev seeds 880.6 -> 894.9).
model:
  class_path: dagger_lightning.models.FeedForwardPolicy
  init_args:
    input_size: 48
    lr: 0.001
    steering_buckets: 11
    gas: 0.5
    brake: 0.4
data:
  batch_size: 64
  val_every: 10
dagger:
  rounds: 7
  epochs_per_round: 2
  episodes_per_round: 10
  validation_episodes: 10
  beta: exponential
  beta_decay: 0.3  # beta 1, 0.3, 0.09, ...: the learner drives from round 1 on
  seed: 0
trainer:
  default_root_dir: runs/quickstart
  accelerator: cpu
  devices: 1
  log_every_n_steps: 20
  logger:
    class_path: lightning.pytorch.loggers.WandbLogger
    init_args:
      project: dagger_lightning
      name: quickstart
      offline: true
