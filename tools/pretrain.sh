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
#   then new wrist cameras (v6): the same recipe re-collected at 60 deg fov with 4x MSAA
#   (DATA2, 0.85 px per mm at the socket against 0.5 at 90 deg, edges anti-aliased), and
#     5. 12000 steps from stage 4, lr 3e-4, Δψ weighted 2 (the shipped run was stopped at
#        step 5500 of a 16000-step schedule and resumed with --steps 12000, so its first
#        5500 steps decayed the learning rate slightly more slowly than this line does)
#   then the goals of DATA2 re-registered centred in the clearance (labels only: the old
#   registration read the plug pressed onto a wall, 0.49 mm off the axis towards world +x),
#   into DATA3, a hard-linked copy of DATA2 with its own index, and
#     6. 3000 steps from stage 5 at lr 1e-4, Δψ weighted 2 (v7)
#   then the arm tracks its commanded tip (WorkcellConfig.track_gain; before, the joint
#   servo leaned a pressed plug ~3 mm sideways, so wiggle frames of the plug on the top face
#   sat mostly on one side of the hole), 28,800 wiggle samples collected with it (DATA4), and
#     7. 4000 steps from stage 6 on DATA3 + DATA4 at lr 1e-4, Δψ weighted 2 (the shipped v8)
#   (Collections made today register centred goals already and wiggle with the tracking
#   arm, so on a fresh run the re-registration moves goals by < 0.15 mm, stages 1-4 see
#   centred labels and DATA/DATA2's wiggle is tracked too, unlike the shipped history. In all about 2 h 30 min of training on 2 idle cores: over the hour
#   aimed for; a from-scratch run straight at the new cameras with the yaw fixes was not
#   tried and might need fewer steps.)
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${DATA:-runs/pretrain_data_v2}
DATA2=${DATA2:-runs/pretrain_data_v3}
DATA3=${DATA3:-runs/pretrain_data_v3c}
DATA4=${DATA4:-runs/wiggle_tracked_v1}
OUT=${OUT:-runs/generalist/generalist.safetensors}
WORK=$(dirname "$OUT")
export MUJOCO_GL=egl
COMMON=(--data "$DATA" --batch 32 --preload --ckpt-every 250 --threads "${THREADS:-0}")
.venv/bin/studio collect dataset --objects train --scenes 6 --sweep 700 --wiggle 180 --out "$DATA" --seed 0 \
  --fov 90 --msaa 0
.venv/bin/studio train "${COMMON[@]}" --out "$WORK/stage1.safetensors" \
  --steps 6000 --width 32 --image-size 96 --pool spatial --val-every 500 --seed 0 --keep-round-yaw
.venv/bin/studio train "${COMMON[@]}" --init "$WORK/stage1.safetensors" \
  --out "$WORK/stage2.safetensors" --steps 1000 --lr 2e-4 --val-every 500 --seed 1
.venv/bin/studio train "${COMMON[@]}" --init "$WORK/stage2.safetensors" \
  --out "$WORK/stage3.safetensors" --steps 5000 --lr 3e-4 --yaw-weight 4 --val-every 1000 --seed 2
.venv/bin/studio train "${COMMON[@]}" --init "$WORK/stage3.safetensors" --out "$WORK/stage4.safetensors" \
  --steps 2500 --lr 1e-4 --yaw-weight 2 --val-every 1250 --seed 3
.venv/bin/studio collect dataset --objects train --scenes 6 --sweep 700 --wiggle 180 --out "$DATA2" --seed 0 \
  --fov 60 --msaa 4
.venv/bin/studio train --data "$DATA2" "${COMMON[@]:2}" --init "$WORK/stage4.safetensors" \
  --out "$WORK/stage5.safetensors" --steps 12000 --lr 3e-4 --yaw-weight 2 --val-every 2000 --seed 4
if [ ! -f "$DATA3/RECENTRED" ]; then
  rm -rf "$DATA3" && cp -al "$DATA2" "$DATA3" && rm -f "$DATA3"/index.sqlite* && cp "$DATA2/index.sqlite" "$DATA3/"
  .venv/bin/python tools/recentre_goals.py "$DATA3" && touch "$DATA3/RECENTRED"
fi
.venv/bin/studio train --data "$DATA3" "${COMMON[@]:2}" --init "$WORK/stage5.safetensors" \
  --out "$WORK/stage6.safetensors" --steps 3000 --lr 1e-4 --yaw-weight 2 --val-every 1500 --seed 5
.venv/bin/studio collect dataset --objects train --scenes 6 --sweep 0 --wiggle 240 --out "$DATA4" --seed 7
.venv/bin/studio train --data "$DATA3" "$DATA4" "${COMMON[@]:2}" --init "$WORK/stage6.safetensors" --out "$OUT" \
  --steps 4000 --lr 1e-4 --yaw-weight 2 --val-every 2000 --seed 6
