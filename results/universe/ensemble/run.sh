#!/usr/bin/env bash
# Session 13: an ensemble of checkpoints (inference only; no training). Each tick samples
# 32 Δp from each member and the controller acts on the mean of the pooled samples.
# Rule fixed before any result (validation objects only, generator seed 2000):
#   candidates E56 = u5 + u6, E57 = u5 + u7 (32 samples per member);
#   the candidate with the higher validation total over seeds 0 + 1 is kept only if that
#   total is >= 189 (u5 alone: 186) AND its 0.1 mm validation at seed 0 is >= 71 (u5: 71)
#   AND its validation seed 2 is >= 89 (u5: 89). A tie between candidates keeps E56 (fewer
#   held-out losses of its second member are not a reason: the held-out set is not looked at).
#   Only then is the held-out table (seeds 0, 1, 2) run, after the choice.
set -euo pipefail
cd "$(dirname "$0")/../../.."
export MUJOCO_GL=egl
OUT=results/universe/ensemble
VAL=/work/runs/universe/objects_val
U5=checkpoints/generalist.safetensors
declare -A M=([E56]=/work/runs/universe/u6/universe_u6.safetensors [E57]=/work/runs/universe/u7/universe_u7.safetensors)
for c in E56 E57; do
  for s in 0 1; do
    f=$OUT/val_${c}_s$s.json
    [ -f "$f" ] || .venv/bin/studio eval --checkpoint $U5 --ensemble ${M[$c]} --samples 32 --objects $VAL \
        --trials 5 --seed $s --workers 2 --json "$f" 2> >(grep -v "eval:" > $OUT/val_${c}_s$s.log)
  done
done
