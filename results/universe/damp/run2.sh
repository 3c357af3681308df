#!/bin/bash
# Session 21: validation of the second candidate (RULE2.md, fixed before the runs), shipped u9,
# K = 32. Resumable (a finished JSON is kept).
set -e
cd "$(dirname "$0")/../../.."
export MUJOCO_GL=egl PYTHONUNBUFFERED=1
R=results/universe/damp
VAL=/work/runs/universe/objects_val
WVAL=/work/runs/wide/objects_val
[ -d $VAL ] || .venv/bin/studio objects generate --n 20 --seed 2000 --out $VAL
[ -f $WVAL/generate.json ] || .venv/bin/studio objects generate --ranges wide --n 20 --seed 7100 --out $WVAL
ev() {  # name objects trials seed extra...
  local out=$R/$1 objs=$2 n=$3 s=$4; shift 4
  [ -f $out.json ] && return 0
  .venv/bin/studio eval --objects $objs --trials $n --seed $s --workers 2 --c2f damp_reversals=true --c2f reversals_to_damp=2 "$@" \
      --json $out.json.tmp > $out.log 2>&1 && mv $out.json.tmp $out.json
}
for s in 0 1 2; do ev ext20val_damp2_s$s results/external20/objects_val 10 $s; done
for s in 0 1 2; do ev procval_damp2_s$s $VAL 5 $s; done
ev procval_c01_damp2_s0 $VAL 5 0 --clearance-mm 0.1
ev wideval_damp2_s0 $WVAL 5 0
