#!/usr/bin/env bash
# A finished run of run_recipe.sh given more DAgger rounds: its run folder copied and resumed from
# last.ckpt with --dagger.rounds ROUNDS; then run_recipe.sh's development evaluations of best.ckpt
# (normal, random, lowcontrast; no test evaluation) and each new round's kept checkpoint on lowcontrast's
# development tracks. Resumable: a finished extension and written files are kept.
#   bash docs/results/robust/extend_rounds.sh FROM NAME SEED ROUNDS [FIT ARGUMENTS ...]
#   bash docs/results/robust/extend_rounds.sh select-lowcontrast rounds10 0 10 \
#       --dagger.validation_palettes "[normal, random, lowcontrast]" --dagger.keep_rounds true
# The fit arguments must be those FROM was fitted with (they are the resumed run's config); a run fitted
# before configs/robust.yaml took class weights (2026-12-22) needs --model.class_weighting none.
# Writes docs/results/robust/NAME/seedSEED/: history.json, wall_time.txt, dev_best_{lowcontrast,normal,random}.json
# and dev_roundR_lowcontrast.json for the new rounds (which need --dagger.keep_rounds true).
set -euo pipefail
PY=${PY:-.venv/bin/python}
from=$1 name=$2 s=$3 rounds=$4
shift 4
export RUNS=${RUNS:-runs/robust-recipes} OUT=${OUT:-docs/results/robust} SDL_VIDEODRIVER=dummy WANDB_MODE=offline
run=$RUNS/$name/seed$s out=$OUT/$name/seed$s
mkdir -p "$out" "$RUNS/$name"
[ -d "$run" ] || cp -a "$RUNS/$from/seed$s" "$run"
old=$("$PY" -c "import json, sys; print(len(json.load(open(sys.argv[1]))['rounds']))" "$RUNS/$from/seed$s/history.json")
if ! grep -q "\"rounds\": $rounds" "$run/history.json" || ! grep -q '"finished": true' "$run/history.json"; then
  start=$(date +%s)
  "$PY" -m dagger_lightning fit --config configs/robust.yaml --dagger.seed "$s" "$@" --dagger.rounds "$rounds" \
    --trainer.default_root_dir "$run" --ckpt_path last
  echo "fit rounds $old-$((rounds - 1)), resumed from $from's last.ckpt (seed $s): $(( $(date +%s) - start )) s" >> "$out/wall_time.txt"
fi
# the run is finished now, so run_recipe.sh fits nothing: it copies history.json and evaluates best.ckpt
DEV=1 LAST=0 TEST=0 DEV_PALETTES="lowcontrast normal random" bash docs/results/robust/run_recipe.sh "$name" "$s"
for ckpt in "$run"/checkpoints/round*.ckpt; do
  r=$(basename "$ckpt" .ckpt)
  file=$out/dev_${r}_lowcontrast.json
  if [ "${r#round}" -ge "$old" ] && [ ! -f "$file" ]; then
    "$PY" -m dagger_lightning evaluate --ckpt_path "$ckpt" --palette lowcontrast --episodes 20 --seed 900000 \
      --no_progress --output "$file"
  fi
done
