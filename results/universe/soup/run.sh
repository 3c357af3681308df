#!/bin/bash
# A weight average ("soup") of the shipped generalist (u5) and u6 (u5 continued on fresh data,
# session 10; same architecture and Δp normalisation; GroupNorm, no running stats), K = 32.
#   .venv/bin/python tools/soup.py checkpoints/generalist.safetensors \
#       /work/runs/universe/u6/universe_u6.safetensors --out /work/runs/universe/soup/soup_u5u6.safetensors
# VALIDATION objects only. Rule fixed before the runs: the soup replaces u5 only if its
# validation total over seeds 0 + 1 beats u5's 186/200 (K = 32, val_u5_K32_s{0,1}) by >= 3, and
# it then scores >= u5's 89 at seed 2.
set -e
cd "$(dirname "$0")/../../.."
export MUJOCO_GL=egl PYTHONUNBUFFERED=1
VAL=/work/runs/universe/objects_val
CK=/work/runs/universe/soup/soup_u5u6.safetensors
[ -f $CK ] || .venv/bin/python tools/soup.py checkpoints/generalist.safetensors \
    /work/runs/universe/u6/universe_u6.safetensors --out $CK
for s in 0 1; do
  out=results/universe/soup/val_soup_u5u6_s$s
  [ -f $out.json ] || nice .venv/bin/studio eval --checkpoint $CK --objects $VAL --trials 5 --seed $s \
      --workers 2 --json $out.json > $out.log 2>&1
done
