#!/bin/bash
# Session 21: validation of a `damp_reversals` candidate, shipped u9, K = 32:
#   bash results/universe/damp/run.sh      # the first: every reversal halves the gain (RULE.md)
#   bash results/universe/damp/run.sh 2    # the second: from the second in a row (RULE2.md)
# Each rule was fixed before its runs. The candidate's reversals_to_damp is named, so the
# runs do not follow a later change of the default. Resumable (a finished JSON is kept).
set -e
cd "$(dirname "$0")/../../.."
export MUJOCO_GL=egl PYTHONUNBUFFERED=1
K=${1:-1}
case $K in 1) TAG=damp ;; 2) TAG=damp2 ;; *) echo "candidate must be 1 or 2, got $K" >&2; exit 2 ;; esac
R=results/universe/damp
VAL=/work/runs/universe/objects_val
WVAL=/work/runs/wide/objects_val
[ -d $VAL ] || .venv/bin/studio objects generate --n 20 --seed 2000 --out $VAL
[ -f $WVAL/generate.json ] || .venv/bin/studio objects generate --ranges wide --n 20 --seed 7100 --out $WVAL
ev() {  # name objects trials seed extra...
  local out=$R/$1 objs=$2 n=$3 s=$4; shift 4
  [ -f $out.json ] && return 0
  .venv/bin/studio eval --objects $objs --trials $n --seed $s --workers 2 \
      --c2f damp_reversals=true --c2f reversals_to_damp=$K "$@" \
      --json $out.json.tmp > $out.log 2>&1 && mv $out.json.tmp $out.json
}
for s in 0 1 2; do ev ext20val_${TAG}_s$s results/external20/objects_val 10 $s; done
for s in 0 1 2; do ev procval_${TAG}_s$s $VAL 5 $s; done
ev procval_c01_${TAG}_s0 $VAL 5 0 --clearance-mm 0.1
ev wideval_${TAG}_s0 $WVAL 5 0
