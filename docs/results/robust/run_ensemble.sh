#!/usr/bin/env bash
# Trained runs of run_recipe.sh driving as one ensemble (`evaluate --ckpt_path A B ...`: the mean
# of their log-probabilities) on the same test seeds as run_recipe.sh (40 on normal from 1000, 20
# on the others); resumable: an evaluation already written is skipped.
#   bash docs/results/robust/run_ensemble.sh seeds NAME 0 1 2   # best.ckpt of training seeds 0, 1, 2
#   bash docs/results/robust/run_ensemble.sh rounds NAME 0      # every round*.ckpt of seed 0's run
# `seeds` writes docs/results/robust/NAME/ensemble-seeds0-1-2/eval_PALETTE.json; `rounds` (a run
# fitted with --dagger.keep_rounds true: its validated rounds) writes NAME/seedS/eval_rounds_PALETTE.json.
# PALETTES names the palettes (default: normal and the six others for seeds, normal random for rounds).
set -euo pipefail
PY=${PY:-.venv/bin/python}
if [ $# -lt 3 ]; then
  echo "usage: run_ensemble.sh seeds NAME SEED SEED [SEED ...] | run_ensemble.sh rounds NAME SEED" >&2; exit 2
fi
kind=$1 name=$2
shift 2
runs=${RUNS:-runs/robust-recipes}/$name out=${OUT:-docs/results/robust}/$name
export SDL_VIDEODRIVER=dummy WANDB_MODE=offline
case $kind in
  seeds)
    ckpts=() && for s in "$@"; do ckpts+=("$runs/seed$s/checkpoints/best.ckpt"); done
    folder=$out/ensemble-seeds$(IFS=-; echo "$*") prefix=eval
    palettes=${PALETTES-normal random green purple blue color color3} ;;
  rounds)
    ckpts=("$runs/seed$1"/checkpoints/round*.ckpt)
    folder=$out/seed$1 prefix=eval_rounds
    palettes=${PALETTES-normal random} ;;
  *) echo "run_ensemble.sh: the first argument must be seeds or rounds, got '$kind'." >&2; exit 2 ;;
esac
if [ ${#ckpts[@]} -lt 2 ]; then
  echo "run_ensemble.sh: an ensemble needs at least 2 checkpoints, found ${#ckpts[@]}: ${ckpts[*]}" >&2; exit 2
fi
mkdir -p "$folder"
for p in $palettes; do
  file=$folder/${prefix}_$p.json
  [ -f "$file" ] && continue
  episodes=20 && [ "$p" = normal ] && episodes=40
  start=$(date +%s)
  "$PY" -m dagger_lightning evaluate --ckpt_path "${ckpts[@]}" --palette "$p" --episodes $episodes --seed 1000 \
    --no_progress --output "$file"
  echo "$kind ensemble of ${#ckpts[@]} on $p: $(( $(date +%s) - start )) s" >> "$folder/wall_time.txt"
done
