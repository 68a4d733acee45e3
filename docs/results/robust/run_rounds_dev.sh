#!/usr/bin/env bash
# The recipe's validated rounds as one policy, decided on the development seeds (900000-900019, 20
# episodes per palette): one training seed of configs/robust.yaml fitted with --dagger.keep_rounds true
# (run_recipe.sh, no test evaluation), then `evaluate --ckpt_path` over each named span of its rounds.
# Resumable: a finished fit is kept and an evaluation already written is skipped.
#   bash docs/results/robust/run_rounds_dev.sh SEED [FIRST-LAST ...]   # default spans: 2-6 4-6
# Writes docs/results/robust/robust-keep-rounds/seedSEED/: run_recipe.sh's files (dev_best_PALETTE.json)
# and dev_rounds{FIRST}-{LAST}_PALETTE.json, with each evaluation's seconds in wall_time.txt.
# DEV_PALETTES names the palettes (default: normal random lowcontrast). RUNS, OUT and PY as run_recipe.sh.
# Its committed seeds 1 and 2 were fitted before configs/robust.yaml took class weights (2026-12-22).
set -euo pipefail
PY=${PY:-.venv/bin/python}
s=$1
shift
spans=("$@")
[ ${#spans[@]} -gt 0 ] || spans=(2-6 4-6)
palettes=${DEV_PALETTES:-normal random lowcontrast}
here=$(dirname "$0")
DEV=1 LAST=0 TEST=0 DEV_PALETTES="$palettes" bash "$here/run_recipe.sh" robust-keep-rounds "$s" --dagger.keep_rounds true
run=${RUNS:-runs/robust-recipes}/robust-keep-rounds/seed$s out=${OUT:-docs/results/robust}/robust-keep-rounds/seed$s
export SDL_VIDEODRIVER=dummy WANDB_MODE=offline
for span in "${spans[@]}"; do
  ckpts=() && for r in $(seq "${span%-*}" "${span#*-}"); do ckpts+=("$run/checkpoints/round$r.ckpt"); done
  for p in $palettes; do
    file=$out/dev_rounds${span}_$p.json
    [ -f "$file" ] && continue
    start=$(date +%s)
    "$PY" -m dagger_lightning evaluate --ckpt_path "${ckpts[@]}" --palette "$p" --episodes 20 --seed 900000 \
      --no_progress --output "$file"
    echo "rounds $span on $p (development seeds): $(( $(date +%s) - start )) s" >> "$out/wall_time.txt"
  done
done
