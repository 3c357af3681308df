#!/usr/bin/env bash
# The shipped generalist's recipe, end to end and resumable (re-run the same command after
# a crash: finished dataset units are skipped, training continues from its last state).
#   data:  20 training objects x 6 randomised scenes x (700 sweep + 180 wiggle) = 105,600
#          samples at 96 px, 15 Hz (about 80 % sweep / 20 % wiggle, as in the paper)
#   model: ResNet18-GN at half width (32) shared over both views, its 3x3 output map kept
#          (--pool spatial; a global average loses the socket's yaw) + diffusion head
#   train: 6000 steps x batch 32 on this 2-core CPU (about an hour)
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${DATA:-runs/pretrain_data}
OUT=${OUT:-runs/generalist/generalist.safetensors}
STEPS=${STEPS:-6000}
export MUJOCO_GL=egl
.venv/bin/studio collect dataset --objects train --scenes 6 --sweep 700 --wiggle 180 --out "$DATA" --seed 0
.venv/bin/studio train --data "$DATA" --out "$OUT" --steps "$STEPS" --batch 32 --width 32 \
  --image-size 96 --pool spatial --preload --ckpt-every 250 --val-every 500 --seed 0 --threads "${THREADS:-0}"
