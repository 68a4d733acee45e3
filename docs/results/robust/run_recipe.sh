#!/usr/bin/env bash
# One training seed of configs/robust.yaml (CONFIG names another) with extra fit arguments, fitted and evaluated;
# resumable: a finished fit is kept, a cut one continues from last.ckpt, and an evaluation
# already written is skipped.
#   bash docs/results/robust/run_recipe.sh NAME SEED [FIT ARGUMENTS ...]
#   bash docs/results/robust/run_recipe.sh class-weights 0          # the recipe as committed (since 2026-12-22)
#   bash docs/results/robust/run_recipe.sh collect-decoupled 0 --model.channels "[16, 32, 64, 128]" \
#       --model.ensemble 1 --model.ensemble_trunks false --model.class_weighting none
#                                                      # the one-network recipe before 2026-12-20
#   bash docs/results/robust/run_recipe.sh netrand 0 --model.augment "[jitter, netrand]"
#   CONFIG=configs/quickstart.yaml bash docs/results/robust/run_recipe.sh quickstart-dev 0   # make run's fit
# Writes docs/results/robust/NAME/seedSEED/: history.json, dev_{best,last}_{normal,random}.json
# (development seeds 900000-900019), eval_best_PALETTE.json (test seeds from 1000: 40 on
# normal, 20 on the others), eval_last_normal.json and wall_time.txt (the fit's seconds, and the test
# evaluation's: the recipe's budget is the two together). DEV=0 skips the development seeds, LAST=0
# last.ckpt's evaluations; PALETTES names the test palettes after normal (default: all six others),
# DEV_PALETTES the development palettes (default: normal random); TEST=0 skips the test evaluation.
# Run from the repository root (or a worktree of it); RUNS, OUT and PY may point elsewhere.
set -euo pipefail
PY=${PY:-.venv/bin/python}
name=$1 s=$2
shift 2
run=${RUNS:-runs/robust-recipes}/$name/seed$s out=${OUT:-docs/results/robust}/$name/seed$s
export SDL_VIDEODRIVER=dummy WANDB_MODE=offline
evaluate() {  # checkpoint palette episodes seed file
  [ -f "$5" ] || "$PY" -m dagger_lightning evaluate --ckpt_path "$1" --palette "$2" --episodes "$3" \
    --seed "$4" --no_progress --output "$5"
}
mkdir -p "$out"
if ! grep -q '"finished": true' "$run/history.json" 2>/dev/null; then
  resume=()
  [ -f "$run/checkpoints/last.ckpt" ] && resume=(--ckpt_path last)
  start=$(date +%s)
  "$PY" -m dagger_lightning fit --config "${CONFIG:-configs/robust.yaml}" --dagger.seed "$s" "$@" \
    --trainer.default_root_dir "$run" "${resume[@]}"
  echo "fit $* (seed $s): $(( $(date +%s) - start )) s" >> "$out/wall_time.txt"
fi
cp "$run/history.json" "$out/"
checkpoints=(best)
[ "${LAST:-1}" = 0 ] || checkpoints+=(last)
if [ "${DEV:-1}" != 0 ]; then
  for c in "${checkpoints[@]}"; do  # development seeds: what decides
    for p in ${DEV_PALETTES:-normal random}; do evaluate "$run/checkpoints/$c.ckpt" $p 20 900000 "$out/dev_${c}_$p.json"; done
  done
fi
palettes=${PALETTES-random green purple blue color color3}
last=${palettes##* }
if [ "${TEST:-1}" != 0 ] && [ ! -f "$out/eval_best_${last:-normal}.json" ]; then  # the test evaluation, timed (a resumed one: its rest)
  start=$(date +%s) driven=()
  for p in normal $palettes; do
    [ -f "$out/eval_best_$p.json" ] && continue
    evaluate "$run/checkpoints/best.ckpt" $p $([ $p = normal ] && echo 40 || echo 20) 1000 "$out/eval_best_$p.json"
    driven+=("$p")
  done
  echo "test evaluation of best.ckpt (${driven[*]}): $(( $(date +%s) - start )) s" >> "$out/wall_time.txt"
fi
[ "${LAST:-1}" = 0 ] || evaluate "$run/checkpoints/last.ckpt" normal 40 1000 "$out/eval_last_normal.json"
