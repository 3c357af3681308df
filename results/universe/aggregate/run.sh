#!/bin/bash
# How the 32 diffusion samples per tick become one Δp (PolicyConfig.aggregate), shipped
# generalist (u5 weights, K = 32). VALIDATION objects only (the 20 of generator seed 2000).
# Rule fixed before the runs: an aggregate replaces the mean only if its validation total over
# seeds 0 + 1 beats the mean's 186/200 (session 11: val_u5_K32_s{0,1}.json, 95 + 91) by >= 3,
# and it then scores >= the mean's 89 at seed 2. First, a reproducibility probe: the mean on
# the first 4 validation objects at seed 0 must give session 11's trial records.
set -e
cd "$(dirname "$0")/../../.."
export MUJOCO_GL=egl PYTHONUNBUFFERED=1
VAL=/work/runs/universe/objects_val
D=results/universe/aggregate
first4=$(ls $VAL/*.toml | head -4 | paste -sd, -)
[ -f $D/probe_mean_s0.json ] || nice .venv/bin/studio eval --objects $first4 --trials 5 --seed 0 \
    --workers 2 --json $D/probe_mean_s0.json > $D/probe_mean_s0.log 2>&1
for how in median trimmed; do
  for s in 0 1; do
    out=$D/val_${how}_s$s
    [ -f $out.json ] || nice .venv/bin/studio eval --objects $VAL --trials 5 --seed $s --aggregate $how \
        --workers 2 --json $out.json > $out.log 2>&1
  done
done
