#!/bin/bash
# The rule is RULE.md beside this script. Resumable: a finished table is kept.
set -e
cd "$(dirname "$0")/../../.."
export MUJOCO_GL=egl PYTHONUNBUFFERED=1
VAL=${VAL:-/work/runs/universe/objects_val}
R=results/universe/hold_descend
ev() {  # name, extra args...
  local out=$R/$1; shift
  [ -f $out.json ] && return 0
  .venv/bin/studio eval --objects $VAL --trials 5 --workers 2 --json $out.json.tmp "$@" > $out.log 2>&1 && mv $out.json.tmp $out.json
}
stage=${1:-1}
if [ "$stage" = 1 ]; then
  ev val_c01_paper_s0 --seed 0 --clearance-mm 0.1
  ev val_c01_hold_s0 --seed 0 --clearance-mm 0.1 --c2f hold_while_descending=true
else
  for s in 0 1 2; do
    ev val_paper_s$s --seed $s
    ev val_hold_s$s --seed $s --c2f hold_while_descending=true
  done
fi
