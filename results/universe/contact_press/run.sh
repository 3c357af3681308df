#!/usr/bin/env bash
# Validation runs for RULE.md. Resumable: a finished JSON is skipped.
set -euo pipefail
cd "$(dirname "$0")/../../.."
VAL=/work/runs/universe/objects_val
out=results/universe/contact_press
run() {  # name seed extra-args...
  local name=$1 seed=$2; shift 2
  local f=$out/val_${name}_seed$seed.json
  [[ -f $f ]] && return 0
  MUJOCO_GL=egl .venv/bin/studio eval --objects "$VAL" --trials 5 --seed "$seed" --workers 2 "$@" --json "$f.tmp" > "$f.log" 2>&1
  mv "$f.tmp" "$f"
}
for s in 0 1 2; do
  run paper $s
  run press1 $s --c2f contact_press_m=0.001
  run press2 $s --c2f contact_press_m=0.002
done
