#!/usr/bin/env bash
# The shipped generalist's recipe, end to end and resumable (re-run the same command after
# a crash: finished dataset units are skipped, each training stage continues from its last
# state, and a finished stage returns at once after loading the data).
#   data:  20 training objects x 6 randomised scenes x (700 sweep + 180 wiggle) = 105,600
#          samples at 96 px, 15 Hz (about 80 % sweep / 20 % wiggle, as in the paper)
#   model: ResNet18-GN at half width (32) shared over both views, its 3x3 output map kept
#          (--pool spatial) + diffusion head
#   train, in four stages on this 2-core CPU (about 66 min of training in all):
#     1. 6000 steps x batch 32, every loss term weighted 1, round pairs included
#        (--keep-round-yaw, as the run that made the shipped weights; x, y, z are learnt,
#        Δψ is not: held-out slope 0)
#     2. 1000 steps, round pairs' Δψ term dropped (their label is 0 by definition, yet the
#        square socket housing shows the yaw)
#     3. 5000 steps, Δψ term weighted 4 (--yaw-weight 4): the socket's yaw is a small cue
#        next to its position; weighted 1 the ε-loss barely rewards it, weighted 4 the
#        held-out Δψ slope went from 0.1 to 0.82 (docs/RESULTS.md), at a cost in xy
#     4. 2500 steps at lr 1e-4, Δψ weighted 2: xy comes back (val 7.1 -> 4.7 mm), yaw stays
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${DATA:-runs/pretrain_data_v2}
OUT=${OUT:-runs/generalist/generalist.safetensors}
WORK=$(dirname "$OUT")
export MUJOCO_GL=egl
COMMON=(--data "$DATA" --batch 32 --preload --ckpt-every 250 --threads "${THREADS:-0}")
.venv/bin/studio collect dataset --objects train --scenes 6 --sweep 700 --wiggle 180 --out "$DATA" --seed 0
.venv/bin/studio train "${COMMON[@]}" --out "$WORK/stage1.safetensors" \
  --steps 6000 --width 32 --image-size 96 --pool spatial --val-every 500 --seed 0 --keep-round-yaw
.venv/bin/studio train "${COMMON[@]}" --init "$WORK/stage1.safetensors" \
  --out "$WORK/stage2.safetensors" --steps 1000 --lr 2e-4 --val-every 500 --seed 1
.venv/bin/studio train "${COMMON[@]}" --init "$WORK/stage2.safetensors" \
  --out "$WORK/stage3.safetensors" --steps 5000 --lr 3e-4 --yaw-weight 4 --val-every 1000 --seed 2
.venv/bin/studio train "${COMMON[@]}" --init "$WORK/stage3.safetensors" --out "$OUT" \
  --steps 2500 --lr 1e-4 --yaw-weight 2 --val-every 1250 --seed 3
