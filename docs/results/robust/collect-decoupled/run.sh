#!/usr/bin/env bash
# The robust recipe collected with argmax and validated, tested with expected steering
# (`--dagger.collect_decode argmax`), one training seed per argument; resumable: a finished
# fit is kept, a cut one continues from last.ckpt, and an evaluation already written is skipped.
#   bash docs/results/robust/collect-decoupled/run.sh 0 1
# Run from the repository root (or a worktree of it); RUNS and PY may point elsewhere.
set -euo pipefail
PY=${PY:-.venv/bin/python}
RUNS=${RUNS:-runs/collect-decoupled}
OUT=${OUT:-docs/results/robust/collect-decoupled}
export SDL_VIDEODRIVER=dummy WANDB_MODE=offline
evaluate() {  # checkpoint palette episodes seed file
  [ -f "$5" ] || "$PY" -m dagger_lightning evaluate --ckpt_path "$1" --palette "$2" --episodes "$3" \
    --seed "$4" --no_progress --output "$5"
}
for s in "$@"; do
  run=$RUNS/seed$s out=$OUT/seed$s
  mkdir -p "$out"
  if ! grep -q '"finished": true' "$run/history.json" 2>/dev/null; then
    resume=()
    [ -f "$run/checkpoints/last.ckpt" ] && resume=(--ckpt_path last)
    start=$(date +%s)
    "$PY" -m dagger_lightning fit --config configs/robust.yaml --dagger.seed "$s" \
      --dagger.collect_decode argmax --trainer.default_root_dir "$run" "${resume[@]}"
    echo "seed $s fit: $(( $(date +%s) - start )) s" >> "$out/wall_time.txt"
  fi
  cp "$run/history.json" "$out/"
  for c in best last; do  # development seeds: what decides
    for p in normal random; do evaluate "$run/checkpoints/$c.ckpt" $p 20 900000 "$out/dev_${c}_$p.json"; done
  done
  evaluate "$run/checkpoints/last.ckpt" normal 40 1000 "$out/eval_last_normal.json"
  evaluate "$run/checkpoints/best.ckpt" normal 40 1000 "$out/eval_best_normal.json"
  for p in random green purple blue color color3; do
    evaluate "$run/checkpoints/best.ckpt" $p 20 1000 "$out/eval_best_$p.json"
  done
done
