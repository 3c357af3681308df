#!/bin/bash
# K = 8 re-run in today's environment. Session 9's K = 8 tables (val_u5_s{0,1}, heldout_u5_s{0,1,2})
# came from the same weights (sha256 69174967...) but do not reproduce bit for bit today (the
# same scene seeds end with other final errors: the .venv was rebuilt in session 10), so the
# K = 8 vs K = 32 comparison is re-made with both K from this environment.
set -euo pipefail
export MUJOCO_GL=egl PYTHONUNBUFFERED=1
S=.venv/bin/studio
VAL=${VAL:-/work/runs/universe/objects_val}
D=results/universe/samples
for s in 0 1; do
  o=$D/val_u5_K8_s$s.json
  [[ -f $o ]] || { $S eval --checkpoint checkpoints/generalist.safetensors --objects $VAL --trials 5 \
      --seed $s --samples 8 --workers 2 --json $o.tmp > $D/val_u5_K8_s$s.log 2>&1 && mv $o.tmp $o; }
done
for s in 0 1 2; do
  o=$D/heldout_u5_K8_s$s.json
  [[ -f $o ]] || { $S eval --checkpoint checkpoints/generalist.safetensors --objects heldout --trials 10 \
      --seed $s --samples 8 --workers 2 --json $o.tmp > $D/heldout_u5_K8_s$s.log 2>&1 && mv $o.tmp $o; }
done
