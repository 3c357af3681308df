#!/bin/bash
# Test-time averaging of more diffusion samples (issue 13's untried lever): u5 (the shipped
# generalist) on the validation objects, seeds 0 and 1, 5 trials each, K samples per tick.
# Rule fixed before the runs: adopt K as the default only if its validation total over
# seeds 0 + 1 beats K = 8's 185/200 (results/universe/val_u5_s{0,1}.json).
# Resumable: a finished table is skipped. Run from the repository root.
set -euo pipefail
export MUJOCO_GL=egl PYTHONUNBUFFERED=1
S=.venv/bin/studio
VAL=${VAL:-/work/runs/universe/objects_val}
D=results/universe/samples
for K in ${KS:-32}; do
  for s in 0 1; do
    o=$D/val_u5_K${K}_s$s.json
    [[ -f $o ]] || { $S eval --checkpoint checkpoints/generalist.safetensors --objects $VAL --trials 5 \
        --seed $s --samples $K --workers 2 --json $o.tmp > $D/val_u5_K${K}_s$s.log 2>&1 && mv $o.tmp $o; }
  done
done
