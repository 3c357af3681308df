#!/usr/bin/env bash
# Session 12: u7 = u5 + 2,500 steps on u6's data (session 10: fresh scenes of the 20 paper
# objects, 100 objects of universe seed 5000, top-face and round-plug wiggle; 134,600 samples)
# with the Δψ loss weighted 8 instead of u6's 2 (u5's last stage: 4). Why: the 0.1 mm failures
# that end aligned laterally carry a 1.0-1.6 deg yaw error, and u6 (weight 2) lost most on
# asymmetric held-out objects (key 30 -> 26, automate-01129 29 -> 25).
# Rule fixed before the runs (VALIDATION objects only): ship u7 only if its validation total over
# seeds 0 + 1 (K = 32) is >= u5's 186 + 3 and its 0.1 mm validation score at seed 0 is >= u5's 71.
# Resumable: re-run after any stop (train resumes from its state; evals skip finished JSONs).
set -euo pipefail
cd "$(dirname "$0")/../../.."
export MUJOCO_GL=egl PYTHONUNBUFFERED=1
R=/work/runs/universe
S=.venv/bin/studio
D=results/universe/u7
mkdir -p $R/u7
[[ -f $R/u7/universe_u7.safetensors && ! -d $R/u7/universe_u7.train ]] || \
$S train --data "$R/u6_paper" "$R/u6_universe" "$R/u6_topface" "$R/u6_round" "$R/u6_round_topface" \
  --init checkpoints/generalist.safetensors --out "$R/u7/universe_u7.safetensors" \
  --steps 2500 --batch 32 --lr 1e-4 --yaw-weight 8 --ckpt-every 250 --val-every 1250 --seed 27 \
  --precision bf16 --threads 2 --preload --fraction 0.85 > $D/train.log 2>&1
echo "train done $(date)"
for s in 0 1; do
  o=$D/val_u7_s$s.json
  [[ -f $o ]] || nice $S eval --checkpoint $R/u7/universe_u7.safetensors --objects $R/objects_val --trials 5 \
      --seed $s --samples 32 --workers 2 --json $o > $D/val_u7_s$s.log 2>&1
done
o=$D/val_c01_u7_s0.json
[[ -f $o ]] || nice $S eval --checkpoint $R/u7/universe_u7.safetensors --objects $R/objects_val --trials 5 \
    --seed 0 --samples 32 --clearance-mm 0.1 --workers 2 --json $o > $D/val_c01_u7_s0.log 2>&1
echo "val done $(date)"
