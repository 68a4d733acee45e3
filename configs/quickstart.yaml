# The README's main job: DAgger on CarRacing on 2 CPU cores, trained on normal colours.
# python -m dagger_lightning fit --config configs/quickstart.yaml
# configs/robust.yaml on normal colours only (the paper's protocol), with netrand (a fresh random
# 3x3 convolution on half of each training batch's frames) for its colour jitter: each frame
# standardised by its own channel statistics, rollouts collected with argmax steering and
# validated/tested with the expected one, best.ckpt from round 2 on.
# Measured (2026-12-18, 2 cores, `fit --config configs/robust.yaml --dagger.seed S --dagger.palette
# normal --model.augment "[netrand]"`, the same settings to the digit; docs/results/robust/netrand-only/):
# fits of 7m35s-8m01s; best.ckpt on test seeds 1000-1039 (`evaluate --episodes 40 --seed 1000`):
# seed 0 920.5 +- 8.7 (min 894.6, 39/40 laps), seed 1 921.0 +- 10.1 (min 890.5, 39/40), seed 2
# 909.9 +- 49.7 (min 616.4, 34/40): 917.2 +- 6.3 over seeds 0-2 (std of the three means), 1 of 120
# episodes under 700; pooled 917.2 [907.9, 922.0] (`python docs/results/robust/pooled.py
# --variant netrand-only 0 1 2`). Seed 0 zero-shot: green 921.0, purple 922.2, blue 919.0,
# color3 917.2, random 673.1 (845.7 with `evaluate --test_draws 4`).
# Earlier forms on the same tracks: colour jitter instead of netrand 904.7 +- 18.6 (3 under 700;
# docs/results/robust/jitter-only/); fixed normalisation, no augmentation, argmax throughout
# 893.6 +- 22.6 (5 under 700), green 324 (docs/results/quickstart/, git show 53ed5ca:configs/quickstart.yaml).
model:
  class_path: dagger_lightning.models.FeedForwardPolicy
  init_args:
    input_size: 48
    lr: 0.001
    steering_buckets: 11
    gas: 0.5
    brake: 0.4
    normalize: frame
    augment: [netrand]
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
  collect_decode: argmax
  validate_from: 2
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
