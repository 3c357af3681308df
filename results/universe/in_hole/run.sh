#!/bin/bash
# Session 20: validation of `hold_in_hole_m` (RULE.md, fixed before the runs): baseline (the
# session-19 default) and candidate (--c2f hold_in_hole_m=0.003), shipped u9, K = 32.
# Resumable (a finished JSON is kept).
set -e
cd "$(dirname "$0")/../../.."
export MUJOCO_GL=egl PYTHONUNBUFFERED=1
R=results/universe/in_hole
VAL=/work/runs/universe/objects_val
WVAL=/work/runs/wide/objects_val
[ -d $VAL ] || .venv/bin/studio objects generate --n 20 --seed 2000 --out $VAL
[ -f $WVAL/generate.json ] || .venv/bin/studio objects generate --ranges wide --n 20 --seed 7100 --out $WVAL
ev() {  # name objects extra...
  local out=$R/$1; shift; local objs=$1; shift
  [ -f $out.json ] && return 0
  .venv/bin/studio eval --objects $objs --trials 5 --seed 0 --workers 2 "$@" --json $out.json.tmp > $out.log 2>&1 \
      && mv $out.json.tmp $out.json
}
for v in base: hole:hold_in_hole_m=0.003; do
  n=${v%%:*}; c=(); [ -n "${v#*:}" ] && c=(--c2f "${v#*:}")
  ev v1_c01_${n}_s0 $VAL --clearance-mm 0.1 "${c[@]}"
  ev v2_wide_${n}_s0 $WVAL "${c[@]}"
  ev v3_own_${n}_s0 $VAL "${c[@]}"
done
