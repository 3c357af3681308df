#!/usr/bin/env bash
# Validation runs for RULE.md, as far as they went (session 15). Resumable: a finished JSON
# is skipped. Stopped after seed 0: both candidates were already more than 2 below the
# paper's controller at seed 0 (95 / 78 / 90), which the rule rejects whatever seeds 1, 2
# give. contact_press_m=0.001 is refused by the CLI since (it never reads as a descent).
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
run paper 0
run press1 0 --c2f contact_press_m=0.001
run press2 0 --c2f contact_press_m=0.002
