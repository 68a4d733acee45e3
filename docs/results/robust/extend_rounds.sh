#!/usr/bin/env bash
# A finished run of run_recipe.sh given more DAgger rounds: its run folder copied and resumed from
# last.ckpt with --dagger.rounds ROUNDS, then best.ckpt on the development seeds (900000-900019) and each
# new round's kept checkpoint on lowcontrast's. Resumable: a finished extension and written files are kept.
#   bash docs/results/robust/extend_rounds.sh FROM NAME SEED ROUNDS [FIT ARGUMENTS ...]
#   bash docs/results/robust/extend_rounds.sh select-lowcontrast rounds10 0 10 \
#       --dagger.validation_palettes "[normal, random, lowcontrast]" --dagger.keep_rounds true
# The fit arguments must be those FROM was fitted with (they are the resumed run's config).
# Writes docs/results/robust/NAME/seedSEED/: history.json, wall_time.txt, dev_best_{lowcontrast,normal,random}.json
# and dev_roundR_lowcontrast.json for the new rounds (which need --dagger.keep_rounds true).
set -euo pipefail
PY=${PY:-.venv/bin/python}
from=$1 name=$2 s=$3 rounds=$4
shift 4
runs=${RUNS:-runs/robust-recipes}
run=$runs/$name/seed$s out=${OUT:-docs/results/robust}/$name/seed$s
export SDL_VIDEODRIVER=dummy WANDB_MODE=offline
mkdir -p "$out" "$runs/$name"
[ -d "$run" ] || cp -a "$runs/$from/seed$s" "$run"
old=$("$PY" -c "import json, sys; print(len(json.load(open(sys.argv[1]))['rounds']))" "$runs/$from/seed$s/history.json")
if ! grep -q "\"rounds\": $rounds" "$run/history.json" || ! grep -q '"finished": true' "$run/history.json"; then
  start=$(date +%s)
  "$PY" -m dagger_lightning fit --config configs/robust.yaml --dagger.seed "$s" "$@" --dagger.rounds "$rounds" \
    --trainer.default_root_dir "$run" --ckpt_path last
  echo "fit rounds $old-$((rounds - 1)), resumed from $from's last.ckpt (seed $s): $(( $(date +%s) - start )) s" >> "$out/wall_time.txt"
fi
cp "$run/history.json" "$out/"
evaluate() {  # checkpoint palette file
  [ -f "$3" ] || "$PY" -m dagger_lightning evaluate --ckpt_path "$1" --palette "$2" --episodes 20 --seed 900000 \
    --no_progress --output "$3"
}
for p in lowcontrast normal random; do evaluate "$run/checkpoints/best.ckpt" $p "$out/dev_best_$p.json"; done
for ckpt in "$run"/checkpoints/round*.ckpt; do
  r=$(basename "$ckpt" .ckpt)
  if [ "${r#round}" -ge "$old" ]; then evaluate "$ckpt" lowcontrast "$out/dev_${r}_lowcontrast.json"; fi
done
