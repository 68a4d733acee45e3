#!/usr/bin/env bash
# make run's job for one training seed, as shipped: `fit --config configs/quickstart.yaml --dagger.seed SEED`, then
# `evaluate` of the policy the fit chose (checkpoints/policy.json) on the 40 test seeds from 1000, each timed; then the
# arm the fit did not choose on the same seeds (best.ckpt where it chose rounds 4-6 as one, and the other way round),
# untimed. Resumable: a finished fit is kept, a cut one continues from last.ckpt, an evaluation written is skipped.
#   bash docs/results/robust/quickstart_seeds.sh NAME SEED
# Writes docs/results/robust/NAME/seedSEED/: history.json, policy.json, eval_policy_normal.json,
# eval_{best,rounds4-6}_normal.json (the other arm) and wall_time.txt (fit and test seconds: make run's budget).
# Run from the repository root; RUNS, OUT and PY may point elsewhere.
set -euo pipefail
PY=${PY:-.venv/bin/python}
name=$1 s=$2
run=${RUNS:-runs/robust-recipes}/$name/seed$s out=${OUT:-docs/results/robust}/$name/seed$s
export SDL_VIDEODRIVER=dummy WANDB_MODE=offline
evaluate() {  # output, then the checkpoints
  local file=$1
  shift
  "$PY" -m dagger_lightning evaluate --ckpt_path "$@" --palette normal --episodes 40 --seed 1000 --no_progress \
    --output "$file"
}
# The fit, resumable and timed into wall_time.txt, as run_recipe.sh fits (none of its evaluations).
CONFIG=configs/quickstart.yaml DEV=0 LAST=0 PALETTES="" TEST=0 bash "$(dirname "$0")/run_recipe.sh" "$name" "$s"
cp "$run/checkpoints/policy.json" "$out/"
if [ ! -f "$out/eval_policy_normal.json" ]; then
  start=$(date +%s)
  evaluate "$out/eval_policy_normal.json" "$run/checkpoints/policy.json"
  echo "test evaluation of policy.json: $(( $(date +%s) - start )) s" >> "$out/wall_time.txt"
fi
c=$run/checkpoints
if grep -q round4.ckpt "$out/policy.json"; then
  [ -f "$out/eval_best_normal.json" ] || evaluate "$out/eval_best_normal.json" "$c/best.ckpt"
else
  [ -f "$out/eval_rounds4-6_normal.json" ] || evaluate "$out/eval_rounds4-6_normal.json" "$c"/round{4,5,6}.ckpt
fi
