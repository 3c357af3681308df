#!/bin/bash
# Session 20: the u5-or-u9 choice of RULE.md, then the test half for the record.
#   bash results/external20/run.sh val     # the runs the rule reads
#   bash results/external20/run.sh test    # after the choice (RULE.md), both checkpoints
# Default controller, K = 32, 10 trials, seeds 0-2. Resumable (a finished JSON is kept).
set -e
cd "$(dirname "$0")/../.."
export MUJOCO_GL=egl PYTHONUNBUFFERED=1
R=results/external20
[ -f $R/split.json ] || python3 $R/split.py > /dev/null
VAL=/work/runs/universe/objects_val
[ -d $VAL ] || .venv/bin/studio objects generate --n 20 --seed 2000 --out $VAL
ev() {  # out checkpoint objects seed extra...
  local out=$1 ck=$2 objs=$3 s=$4; shift 4
  [ -f $out.json ] && return 0
  .venv/bin/studio eval --checkpoint $ck --objects $objs --trials ${TRIALS:-10} --seed $s --workers 2 "$@" \
      --json $out.json.tmp > $out.log 2>&1 && mv $out.json.tmp $out.json
}
U5=checkpoints/generalist_u5.safetensors
U9=checkpoints/generalist.safetensors
if [ "${1:-val}" = val ]; then
  for s in 0 1 2; do
    ev $R/val_u9_s$s $U9 $R/objects_val $s
    ev $R/val_u5_s$s $U5 $R/objects_val $s
  done
  for s in 0 1 2; do TRIALS=5 ev $R/procval_u5_s$s $U5 $VAL $s; done
  TRIALS=5 ev $R/procval_c01_u5_s0 $U5 $VAL 0 --clearance-mm 0.1
else
  for s in 0 1 2; do
    ev $R/test_u9_s$s $U9 $R/objects_test $s
    ev $R/test_u5_s$s $U5 $R/objects_test $s
  done
fi
