# The README's main job: DAgger on CarRacing on 2 CPU cores, trained on normal colours.
# python -m dagger_lightning fit --config configs/quickstart.yaml
# configs/robust.yaml's one-network form (16-128 channels; robust.yaml now trains three half-width
# networks) on normal colours only (the paper's protocol), with netrand (a fresh random
# 3x3 convolution on half of each training batch's frames) for its colour jitter: each frame
# standardised by its own channel statistics, rollouts collected with argmax steering and
# validated/tested with the expected one, best.ckpt from round 3 on (robust.yaml: round 2).
# Measured (2026-12-18, 2 cores, `fit --config configs/robust.yaml --dagger.seed S --dagger.palette
# normal --model.augment "[netrand]"` with robust.yaml as it was then, the same settings to the digit
# but validation from round 2;
# docs/results/robust/netrand-only-seeded/):
# fits of 8m17s-10m19s on a slow hour; best.ckpt on test seeds 1000-1039 (`evaluate --episodes 40 --seed 1000`):
# seed 0 922.2 +- 8.5 (min 901.2, 40/40 laps), seed 1 919.3 +- 10.1 (min 892.7, 38/40), seed 2
# 903.1 +- 99.2 (min 303.6, 37/40): 914.9 +- 10.3 over seeds 0-2 (std of the three means), 1 of 120
# episodes under 700; pooled 914.8 [897.0, 922.5] (`python docs/results/robust/pooled.py
# --variant netrand-only-seeded 0 1 2`); last.ckpt 885.6. Seed 0 zero-shot: green 917.3, purple 911.5,
# blue 885.3, color 904.5, color3 918.2, random 829.6. (Before the augmentations were seeded per
# step, other draws: 917.2 +- 6.3, docs/results/robust/netrand-only/.)
# With the two-pass standardisation and idle env slots (2026-12-20, commit bb74666, seed 0,
# `python bench/quickstart.py` in `make bench`): fit 7.0 min + evaluate 1.1 min, best.ckpt
# 917.0 +- 31.8 (min 729.4, 38/40, none under 700); another draw (the standardisation moved the floats).
# With the fused AdamW (2026-12-20 03:33 UTC, the same command): fit 6.9 min + evaluate 1.3 min,
# 915.5 +- 34.6 (min 706.0, 38/40, none under 700).
# With validation from round 3 (2026-12-20 06:46 UTC, fit then `make run`'s evaluate, alone on the cores, a slow
# hour; docs/results/robust/quickstart-validate-from-3/): best.ckpt round 6, 915.5 +- 34.6 as at 03:33 to the digit;
# validation 74 s for 4 rounds, fit 7.9 min + evaluate 1.0 min, rollouts 181 s against 133 s at 03:33.
# On a faster hour (2026-12-20 11:11 UTC, `python bench/quickstart.py`, alone on the cores): fit 6.1 min +
# evaluate 1.0 min = 7.1 min, the same 915.5 +- 34.6 (min 706.0, 38/40, none under 700).
# Today's code, training seeds 0-4 (2026-12-22 10:25-12:10 UTC, a fast hour, alone on the cores; `CONFIG=configs/
# quickstart.yaml LAST=0 PALETTES="" bash docs/results/robust/run_recipe.sh quickstart-dev S`): fit + evaluate
# 7m04s-9m33s, best.ckpt 912.0 / 838.1 / 919.9 / 920.1 / 852.4 on the 40 test seeds, 888.5 +- 39.9, 11 of 200 under
# 700 (the form before class weights). With class_weighting: inverse-sqrt (this file since then): 918.3 +- 2.7, none
# under 700 (914.8-921.8 per seed). Chosen on 110 development tracks per seed (900000-900109): 915.4 against 911.6,
# 9 under 700 against 11; on 60 of them the two had been level (914.4 against 912.9, 7 against 5), so the decision
# came from the larger set (docs/results/robust.md, fourth session of 2026-12-22).
# Those were one float path's draw (two frames per forward pass). Since each frame is forwarded alone (2026-12-22
# 16:03 UTC on; `... run_recipe.sh quickstart-frame-by-frame S`, fits of 6m28s-7m09s alone on the cores): seeds 0-4
# 881.4 / 883.7 / 921.7 / 919.7 / 916.1, 904.5 +- 20.2, 6 of 200 under 700 (seeds 0 and 1: 3 each), so the targets
# hold on seeds 2-4 (docs/results/robust.md, "Session of 2026-12-22 16:03 UTC").
# With selection_margin 2 (2026-12-24, chosen by a rule written before the runs on 60 development tracks of seeds 0
# and 5-8: 902.3 and 13 of 300 under 700 against the best-mean rule's 899.0 and 15; averaging rounds 4-6 and keeping
# the last round lost, 846.0 / 41 and 826.0 / 52): it changes seed 0's pick of seeds 0-4 (round 5 for round 3:
# 904.1 +- 68.0, 1 under 700, on the 40 test seeds), so seeds 0-4 score 909.1 +- 15.7 with 4 of 200 under 700
# (`... run_recipe.sh quickstart-keep-rounds S --dagger.keep_rounds true`, docs/results/robust.md, "Session of
# 2026-12-23 22:17 UTC"). The study's seeds 5-8: 920.4 / 879.9 / 902.8 / 910.7, so over nine seeds 906.6 +- 15.6,
# 9 of 360 under 700: the targets (>= 910, none under 700) hold on seeds 2-5; the misses are stalls, not spins.
# The class weights kept on fresh seeds 9-12 (2026-12-24, a rule written before the fits, 60 dev tracks: 2 of 240
# under 700 against 6 without them; `... run_recipe.sh quickstart-cw-weighted S`): test seeds 920.6 / 894.3 / 888.9
# / 909.9, seeds 13-14 (after it) 914.3 / 918.2, so over fifteen seeds 0-14 907.0 +- 14.2 with 14 of 600 under
# 700 (robust.md, "Session of 2026-12-24 02:36 UTC").
# On an AVX-512 CPU (2026-12-24 09:52 UTC, fresh seeds 15-22, `... run_recipe.sh quickstart-perturb-none S`): fits of
# 3m18s-4m51s, test seeds 880.8 +- 45.9 with 23 of 320 under 700 (seeds 17 and 22 collapsed). Steering bursts in the
# rollouts (--dagger.perturb_rate 0.002 --dagger.perturb_steps 10) lost on 60 dev tracks per seed: 63 of 480 under 700
# against 31 (robust.md, "Session of 2026-12-24 09:52 UTC").
# A third of the learning rate (2026-12-24 12:31-14:47 UTC, the same CPU, fresh seeds 23-30, a rule written before the
# fits; `... run_recipe.sh quickstart-lr3e-4 S --model.lr 3e-4` against `quickstart-lr1e-3 S`): on 60 dev tracks per seed
# 919.3 +- 7.0 with 2 of 480 under 700 against 904.7 +- 40.3 with 11 at 1e-3, fits of 3m44s-4m47s; an EMA of the
# weights (--dagger.ema_decay 0.999, the third arm) lost, 12 of 360 against 10 (robust.md, "Session of 2026-12-24 12:30
# UTC"). Against it (2026-12-24 15:54-17:35 UTC, the same CPU and seeds, a rule written before the fits, 110 dev tracks
# per seed, `python docs/results/robust/dev110.py quickstart-lr3e-4 quickstart-cosine quickstart-lr1.5e-4 --seeds 23-30`):
# --dagger.lr_schedule cosine 10 of 880 under 700 and lr 1.5e-4 12 of 660, against this file's 5: both lost.
# Then (2026-12-24 18:18-20:23 UTC, the same CPU and seeds, a rule written before the fits): 30 validation tracks
# (--dagger.validation_episodes 30) kept the same weights on six seeds of eight and drove the same 5 of 880 under 700
# (fits of 340-515 s); 15 episodes a round 9 of 660 against 5, fits of 355-653 s: both lost (robust.md).
# The same runs' rounds 4-6 as one policy (evaluate --ckpt_path round4.ckpt round5.ckpt round6.ckpt, 2026-12-24 21:39-22:29
# UTC): 5 of 880 under 700 on the development tracks, a tie, so this file stays; on the test seeds, after the decision,
# 917.7 +- 3.8 with 1 of 320 under 700 (robust.md, "Session of 2026-12-24 21:13 UTC").
# Its replication on fresh seeds 31-35 (2026-12-24 22:40-23:46 UTC, the same CPU, the same rule;
# `... run_recipe.sh quickstart-snapshot S --dagger.keep_rounds true`) drove 9 of 550 under 700 against best.ckpt's 11,
# so since 2026-12-25 `make run` keeps the rounds (keep_rounds below) and evaluates rounds 4-6 as one; test seeds
# (after the decision, 2026-12-25) 899.3 +- 26.0 with 6 of 200 under 700 against best.ckpt's 899.6 +- 12.7 with 9, but
# 155 laps of 200 against 172 (seed 32's collapsed rounds: 11 of 40); over seeds 23-35, 910.6 +- 17.9 with 7 of 520
# under 700 against 907.4 +- 15.6 with 14, the target on 9 seeds of 13 against 7 (README, "Quick start").
# The guard (2026-12-25 00:43-02:02 UTC, the same CPU, fresh seeds 36-40, a rule written before the fits; `... run_recipe.sh
# quickstart-guard S`, `validate_rounds.py`, `dev110.py`): the fit drives the snapshot on its validation tracks and keeps
# it only within selection_margin of best.ckpt (V). On 110 dev tracks per seed V 918.4 +- 3.1 with 5 of 550 under 700 and
# 533 laps, rounds 4-6 always 903.7 +- 30.2 with 19 and 513, best.ckpt 914.9 +- 10.6 with 9 and 529 (seed 36's rounds 4-6
# collapsed: V kept best.ckpt there, and on seed 38). Fits of 336-477 s; the snapshot's validation adds ~25 s. On the
# 40 test seeds (after the decision): V 915.3 +- 4.6 with 1 of 200 under 700, the target on 4 seeds of 5.
# As shipped, on fresh seeds 41-45 (2026-12-25 04:11-04:55 UTC, alone on the cores, measured, nothing chosen on it;
# `bash docs/results/robust/quickstart_seeds.sh quickstart-shipped S`): 915.7 +- 4.9 with 2 of 200 under 700; over seeds
# 36-45 915.5 +- 4.5 with 3 of 400 (best.ckpt alone 10, rounds 4-6 alone 12), the target on 7 seeds of 10; make run
# (fit + test) 6.9-8.6 min, median 7.2.
# Earlier forms on the same tracks: colour jitter instead of netrand 904.7 +- 18.6 (3 under 700;
# docs/results/robust/jitter-only/); fixed normalisation, no augmentation, argmax throughout
# 893.6 +- 22.6 (5 under 700), green 324 (docs/results/quickstart/, git show 53ed5ca:configs/quickstart.yaml).
model:
  class_path: dagger_lightning.models.FeedForwardPolicy
  init_args:
    input_size: 48
    lr: 0.0003  # 1e-3 until 2026-12-24: on fresh seeds 23-30, 2 of 480 development episodes under 700 against 11 (robust.md)
    steering_buckets: 11
    gas: 0.5
    brake: 0.4
    normalize: frame
    augment: [netrand]
    class_weighting: inverse-sqrt  # rare classes (hard steering, braking, coasting) weighed up: no test episode under 700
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
  validate_from: 3  # round 2 validated best in 4 of 44 runs (docs/results/robust.md); a fifth less validation
  selection_margin: 2  # a later round within 2 points of the best replaces it: chosen over 5 rules on 60 dev tracks (robust.md, 2026-12-23/24)
  keep_rounds: true  # round{i}.ckpt of each validated round, for the snapshot below
  snapshot_rounds: 3  # rounds 4-6 as one is the policy (checkpoints/policy.json) where it validates within 2 of best.ckpt:
  snapshot_rule: margin  # fresh seeds 36-40, 5 of 550 dev episodes under 700 against 19 for rounds 4-6 always (robust.md, 2026-12-25)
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
