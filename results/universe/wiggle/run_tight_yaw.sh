#!/bin/bash
# After run_tight.sh (a smaller x-y wiggle lost at 0.1 mm: 71 -> 66 -> 60 of 100): many of the
# 0.1 mm failures sit within 0.1 mm laterally with a 1-1.5 deg yaw error, so a small phase-3 yaw
# wiggle (C2FParams.yaw_noise_rad) on top of the paper's 3 mm x-y wiggle. VALIDATION objects only,
# the same rule as run_tight.sh (>= +5 of 100 at 0.1 mm, then the natural-clearance check).
set -e
cd "$(dirname "$0")/../../.."
export MUJOCO_GL=egl PYTHONUNBUFFERED=1
VAL=/work/runs/universe/objects_val
for y in 0.0175 0.035; do
  out=results/universe/wiggle/val_c01_yaw${y}_s0
  [ -f $out.json ] && continue
  nice .venv/bin/studio eval --objects $VAL --trials 5 --seed 0 --clearance-mm 0.1 --c2f yaw_noise_rad=$y \
      --workers 2 --json $out.json > $out.log 2>&1
done
