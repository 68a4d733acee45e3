# The robust recipe: drive the road whatever its colour (the robust-learners issue).
# python -m dagger_lightning fit --config configs/robust.yaml
# What makes it robust: half the training episodes under gymnasium's random colours (the
# expert's labels ignore colour, so they stay right), each frame standardised by its own
# channel statistics (normalize: frame), and kornia colour jitter with hue rotation.
# DAgger's rollouts read the learner's steering as its most likely bucket (collect_decode:
# argmax), so the expert labels the states an argmax learner drifts into; validation, test
# and evaluate read it as its expected value (the model's steering_decode, the default).
# The best checkpoint is chosen on 10 validation tracks per training palette, from round 2 on.
# Budget (2026-12-18, 2 cores, seed 0, `DEV=0 LAST=0 bash docs/results/robust/run_recipe.sh
# validate-from-2 0`): fit 12m31s + test evaluation 8m22s (160 episodes) = 20m53s; bit-identical
# to the seed-0 run below, which validated every round (~25 min at that hour's slower speed).
# Measured (2026-12-18, 2 cores, training seeds 0-2, fits of 19m05s-22m48s, the longest beside
# short test runs; `bash docs/results/robust/run_recipe.sh collect-decoupled S`, docs/results/robust.md):
# best.ckpt on test seeds (`evaluate --ckpt_path .../best.ckpt --palette P --episodes 20 --seed 1000`,
# 40 episodes on normal), pooled with `python docs/results/robust/pooled.py --variant collect-decoupled 0 1 2`:
# normal 920.4 [918.4, 922.2] (116/120 laps), green 919.1, purple 909.9, blue 919.5, color 915.5,
# color3 915.6, random 880.8 [836.8, 913.8] (50/60 laps); per seed on random 864.2, 889.1, 889.0.
# last.ckpt on normal 919.2 (114/120). Against the same recipe collected with expected steering
# (seeds 0-2, the same test tracks): random +78.7 [-0.6, +159.3], green +66.0 [+8.6, +140.5].
# These figures predate the per-step seeding of the augmentations (2026-12-18, docs/design.md):
# the code draws other jitter now, so a rerun is another draw of the same recipe. Rerun under
# today's code (2026-12-20, 2 cores, seeds 0-2, `DEV=0 LAST=1 bash docs/results/robust/run_recipe.sh
# robust-rounds S --dagger.keep_rounds true`, fits of 7m20s-13m23s): best.ckpt scored lower on every
# palette, normal 888.3 +- 30.4 over the seeds (95/120 laps: 28, 39 and 28 of 40; most of the lost
# laps ran out of their 1,000 steps short of the line), random 826.6 +- 15.5; the cause is not found.
# Earlier forms of the recipe (argmax throughout; expected throughout) and their figures are
# in docs/results/robust.md, with what did not pay: 15 episodes a round, two in three random
# (`--dagger.palette "[normal, random, random]"`, seed 0, 2026-12-20) lost every palette but blue.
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
  collect_decode: argmax
  validate_from: 2  # rounds 0 and 1 (the demonstration and the first mixture) were never the best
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
