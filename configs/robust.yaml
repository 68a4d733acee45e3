# The robust recipe: drive the road whatever its colour (the robust-learners issue).
# python -m dagger_lightning fit --config configs/robust.yaml
# What makes it robust: half the training episodes under gymnasium's random colours (the
# expert's labels ignore colour, so they stay right), each frame standardised by its own
# channel statistics (normalize: frame), and kornia colour jitter with hue rotation.
# The best checkpoint is chosen on 10 validation tracks per training palette.
# Measured (2026-12-13, 2 cores, seed 0, one run; docs/results/robust.md): best.ckpt on test seeds,
# `evaluate --ckpt_path runs/robust/checkpoints/best.ckpt --palette P --episodes 20 --seed 1000`
# (40 episodes on normal): normal 917.8 (38/40 laps), green 918.1, purple 916.0, blue 910.7,
# color 896.4, color3 912.1, random 872.4 (917.6 without its one road-coloured-like-grass draw).
# Training seed 1 (2026-12-16, `--dagger.seed 1`, the same test seeds): normal 900.0 (31/40 laps),
# green 914.1, purple 918.5, blue 912.3, color 905.4, color3 914.7, random 859.7; seeds 0 and 1
# pooled (`python docs/results/robust/pooled.py 0 1`): normal 908.9 [886.7, 919.6], random 866.0.
# The figures above read steering as argmax. With the default since, steering_decode: expected
# (2026-12-16, seed 0, the same commands): normal 921.1 +- 9.9 (min 887.9, 38/40 laps), random
# 837.6 +- 214.3 (14/20 laps; 880.8 without its one ambiguous draw); docs/results/robust.md.
# Seeds 0-2 with expected (2026-12-18, `python docs/results/robust/pooled.py --decode expected 0 1 2`):
# best.ckpt normal 916.8 [908.5, 921.8] (110/120 laps), last.ckpt 919.9 (115/120); random 802.1
# [732.5, 863.8] (42/60); green 853.2, purple 918.4, blue 914.1, color 906.5, color3 902.8 (seeds 1-2).
model:
  class_path: dagger_lightning.models.FeedForwardPolicy
  init_args:
    input_size: 48
    lr: 0.001
    steering_buckets: 11
    gas: 0.5
    brake: 0.4
    normalize: frame
    augment: [jitter]
data:
  batch_size: 64
  val_every: 10
dagger:
  rounds: 7
  epochs_per_round: 2
  episodes_per_round: 10
  validation_episodes: 10
  palette: [normal, random]
  beta: exponential
  beta_decay: 0.3
  seed: 0
trainer:
  default_root_dir: runs/robust
  accelerator: cpu
  devices: 1
  log_every_n_steps: 20
  logger:
    class_path: lightning.pytorch.loggers.WandbLogger
    init_args:
      project: dagger_lightning
      name: robust
      offline: true
