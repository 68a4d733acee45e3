# The robust recipe: drive the road whatever its colour (the robust-learners issue).
# python -m dagger_lightning fit --config configs/robust.yaml
# What makes it robust: half the training episodes under gymnasium's random colours (the
# expert's labels ignore colour, so they stay right), each frame standardised by its own
# channel statistics (normalize: frame), kornia colour jitter with hue rotation, and three
# half-width networks in one run (ensemble: 3, ensemble_trunks: true) that drive, validate and
# are saved as one policy on the mean of their log-probabilities, trained with class weights
# (class_weighting: inverse-sqrt: each class's cross-entropy weighed by 1/sqrt of its running
# frequency, so the rare hard-steering, braking and coasting labels of a spin count more).
# DAgger's rollouts read the learner's steering as its most likely bucket (collect_decode:
# argmax), so the expert labels the states an argmax learner drifts into; validation, test
# and evaluate read it as its expected value (the model's steering_decode, the default).
# The best checkpoint is chosen on 10 validation tracks per training palette, from round 2 on.
# Measured (2026-12-22, 2 cores, AMD EPYC without AVX-512, training seeds 0-3, `LAST=0 bash
# docs/results/robust/run_recipe.sh class-weights S --model.class_weighting inverse-sqrt`, which is this file;
# docs/results/robust.md, third session of 2026-12-22): fits of 21m25s-26m16s, test evaluations (160 episodes) of
# 10m44s-11m38s; without class weights the same CPU fitted in 22m39s and 26m51s (robust-keep-rounds; 2026-12-20's CPU,
# with AVX-512, in 9-14 min). best.ckpt on test seeds, mean of the seeds' means (`python
# docs/results/robust/ablations.py class-weights/0,1,2,3`): normal 920.1 (152/160 laps), green 919.9, purple 914.7,
# blue 919.2, color 919.6, color3 915.9, random 866.9 (per seed 842.5, 880.1, 869.5, 875.4); 7 of 640 episodes under
# 800, against 18 without class weights, every palette's mean above theirs (normal +1.9 [-3.4, 9.7], random +15.6
# [-47.8, 79.2], `ablations.py class-weights/0,1,2,3 robust-trunks3-half/0,1,2,3 --difference`), every interval across
# zero. Training seed 1 meets every per-run target (random 880.1, 40/40 laps on normal, purple 903.2 the lowest fixed
# palette); seeds 0, 2 and 3 miss random (under 880, test track 1007's road within 12 per channel of its grass among
# them) and the laps (37-38/40: tiles cut at corners, 49 of the 640 episodes end 10 tiles or fewer short of a lap).
# Before class weights, measured (2026-12-20, 2 cores, training seeds 0-2, `DEV=1 LAST=0 bash
# docs/results/robust/run_recipe.sh robust-trunks3-half S --model.ensemble 3 --model.ensemble_trunks true
# --model.channels "[8, 16, 32, 64]"`, this file without class_weighting; docs/results/robust.md): fits of 9m09s,
# 9m47s and 14m00s, test evaluations (160 episodes) of 5m22s-8m26s, 15m09s-22m26s in all. best.ckpt on test seeds
# (`evaluate --ckpt_path .../best.ckpt --palette P --episodes 20 --seed 1000`, 40 episodes on normal), mean of the
# seeds' means (`python docs/results/robust/ablations.py robust-trunks3-half/0,1,2`): normal 918.6 (116/120 laps),
# green 915.4, purple 904.3, blue 916.4, color 919.0, color3 915.6, random 855.6 (per seed 910.0, 846.8, 810.0). One
# network of 16-128 channels under the same code (the recipe before this change, `robust-rounds`): normal 888.3
# (95/120), random 826.6, color 840.6; the difference, +30.2 on normal and +78.4 [+27.1, +146.0] on color, is
# `ablations.py robust-trunks3-half/0,1,2 robust-rounds/0,1,2 --difference`. Per run the targets are still missed:
# seed 0 finishes 37/40 laps on normal, seeds 1 and 2 stay under 880 on random, and seed 2 scores 871.7 on purple. The
# experiments below were measured against that form of the recipe ("this recipe" in them), before the class weights.
# Five half-width networks (--model.ensemble 5, seeds 0-1, 2026-12-21) scored 848.1 and 848.3 on random (these
# three: 910.0 and 846.8) and train at two thirds of three networks' samples/s (bench/models.py's measure).
# A quarter of the episodes on lowcontrast (palette: [normal, random, normal, lowcontrast], seeds 0-2, 2026-12-21)
# scored 844.1 on random and 738.1 on the low-contrast test tracks (this recipe, seeds 0-3: 851.3 and 730.0).
# normalize: playfield (statistics without the HUD and the car; seeds 0 and 3, development seeds, 2026-12-21)
# scored 839.7 and 828.6 on lowcontrast's development tracks (this recipe: 889.6 and 838.0); three more rounds
# on top of these seven (docs/results/robust/extend_rounds.sh) scored 919.7 and 900.0 there, and their last.ckpt
# 916.7 and 844.2 on random's test seeds (this recipe's best.ckpt: 910.0 and 838.3); two seeds, not adopted yet.
# Ten rounds from scratch (--dagger.rounds 10, training seeds 0 and 1, with seed 3's resumed run, 2026-12-21):
# normal 916.1 and random 867.4 on the test seeds against these seeds' 916.9 and 865.0, green 903.0 (915.2), color3
# 898.2 (913.3), fits of 40-51 min on a slow, shared hour; not adopted (docs/results/robust.md, fourth session
# of 2026-12-21). Its rounds 4-6 driven as one policy (run_rounds_dev.sh S 4-6, training seeds 1 and 2, development
# seeds, 2026-12-22): normal -6.0, random +9.6, lowcontrast +5.0 against best.ckpt, every interval across zero, at 1.8x
# the evaluation time (rounds 2-6: -4.8, +7.4, +4.1 at 2.7x); not adopted (docs/results/robust.md, session of
# 2026-12-22).
# Class weights were chosen on the development seeds (run_recipe.sh class-weights S, 2026-12-22, seeds 0-3): no
# episode turned round (0 of 240 against 8 of 120), 5 under 800 against 19 of 320, normal +14.6, random +12.7,
# lowcontrast +31.1 against the same seeds' runs without them, every interval across zero.
# The pedal head's weights alone (--model.class_weighting inverse-sqrt-pedal, training seeds 1-2, development seeds,
# 2026-12-22): 2 of 120 episodes missed tiles against 13, but 5 turned round against 0, and lowcontrast fell by 47.9
# [-120.1, 29.3] (`ablations.py pedal-weights/1,2 class-weights/1,2 --difference --dev`); not adopted.
# Earlier forms of the recipe and their figures are in docs/results/robust.md, with what did not pay.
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
    channels: [8, 16, 32, 64]  # half the quickstart's widths, so that three networks train in one's time
    ensemble: 3
    ensemble_trunks: true  # three whole networks acting on their mean log-probabilities
    class_weighting: inverse-sqrt  # rare classes (hard steering, braking, coasting) weighed up: fewer spins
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
