#!/usr/bin/env bash
# Session 18, after the four points: one more with every procedural object of the pool (275 + 20 paper).
set -euo pipefail
cd /work/snap18
export MUJOCO_GL=egl PYTHONPATH=/work/snap18
exec /work/main/.venv/bin/python tools/scaling_curve.py --paper /work/runs/universe/u6_paper \
  --pool /work/runs/universe/u6_universe /work/runs/wide/d_wide --points 295 \
  --init checkpoints/paper_generalist.safetensors --steps 3000 --lr 2e-4 --yaw-weight 2 --seed 41 \
  --val-objects /work/runs/universe/objects_val --seeds 0,1,2 --trials 5 \
  --out /work/main/results/universe/scaling_full --work /work/runs/scaling18
