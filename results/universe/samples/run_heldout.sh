#!/bin/bash
# After the choice (K = 32, made on validation objects only: run.sh + run_tiebreak.sh), the
# reports: zero-shot on the 15 held-out objects at seeds 0, 1, 2 with K = 32 (K = 8's are
# results/universe/heldout_u5_s{0,1,2}.json), and the 0.1 mm clearance row of
# `studio experiment clearance` (rectangle, round-1, type-c, key x 10, seed 0) with K = 8
# (to check it reproduces exp_clearance_u5.json's 31/40) and K = 32.
set -euo pipefail
export MUJOCO_GL=egl PYTHONUNBUFFERED=1
S=.venv/bin/studio
D=results/universe/samples
for s in 0 1 2; do
  o=$D/heldout_u5_K32_s$s.json
  [[ -f $o ]] || { $S eval --checkpoint checkpoints/generalist.safetensors --objects heldout --trials 10 \
      --seed $s --samples 32 --workers 2 --json $o.tmp > $D/heldout_u5_K32_s$s.log 2>&1 && mv $o.tmp $o; }
done
for K in 32 8; do
  o=$D/clearance01_u5_K$K.json
  [[ -f $o ]] || { $S eval --checkpoint checkpoints/generalist.safetensors --objects rectangle,round-1,type-c,key \
      --trials 10 --seed 0 --clearance-mm 0.1 --samples $K --workers 2 --json $o.tmp > $D/clearance01_u5_K$K.log 2>&1 && mv $o.tmp $o; }
done
