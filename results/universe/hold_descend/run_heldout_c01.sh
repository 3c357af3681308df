#!/bin/bash
# After the choice (RULE.md): the clearance table's 0.1 mm row (rectangle, round-1, type-c, key
# x 10 trials, seed 0, the shipped generalist), both controllers, reported only.
set -e
cd "$(dirname "$0")/../../.."
export MUJOCO_GL=egl PYTHONUNBUFFERED=1
R=results/universe/hold_descend
for v in paper:false hold:true; do
  n=${v%%:*}; out=$R/heldout_c01_${n}_s0
  [ -f $out.json ] && continue
  .venv/bin/studio eval --objects rectangle,round-1,type-c,key --trials 10 --seed 0 --clearance-mm 0.1 \
      --c2f hold_while_descending=${v##*:} --workers 2 --json $out.json.tmp > $out.log 2>&1 && mv $out.json.tmp $out.json
done
