#!/bin/bash
# Phase-3 wiggle half-width (C2FParams.noise_m) at 0.1 mm clearance, VALIDATION objects only
# (the 20 procedural objects of generator seed 2000: studio objects generate --n 20 --seed 2000
# --out /work/runs/universe/objects_val), shipped generalist (K = 32), 5 trials, seed 0.
# Rule fixed before the runs: a candidate goes on to the natural-clearance check only if it
# beats the paper's 3 mm by >= 5 of 100 here; it is adopted only if, at each object's own
# clearance, seeds 0 + 1, it scores no less than 3 mm's 186/200 minus 2.
set -e
cd "$(dirname "$0")/../../.."
export MUJOCO_GL=egl PYTHONUNBUFFERED=1
VAL=/work/runs/universe/objects_val
for n in 0.003 0.0015 0.0008; do
  out=results/universe/wiggle/val_c01_noise${n}_s0
  [ -f $out.json ] && continue
  nice .venv/bin/studio eval --objects $VAL --trials 5 --seed 0 --clearance-mm 0.1 --c2f noise_m=$n \
      --workers 2 --json $out.json > $out.log 2>&1
done
