#!/bin/bash
# Issue 13's sanity tables with the shipped default (u5, K = 32): the 20 training objects and
# ten procedural objects of a generator seed never used for training or validation (3000:
# studio objects generate --n 10 --seed 3000 --out /work/runs/universe/objects_new), seed 0.
set -e
cd "$(dirname "$0")/../../.."
export MUJOCO_GL=egl PYTHONUNBUFFERED=1
N=/work/runs/universe/objects_new
[ -d $N ] || .venv/bin/studio objects generate --n 10 --seed 3000 --out $N
D=results/universe/samples
[ -f $D/train_u5_K32_s0.json ] || nice .venv/bin/studio eval --objects train --trials 10 --seed 0 --workers 2 \
    --json $D/train_u5_K32_s0.json > $D/train_u5_K32_s0.log 2>&1
[ -f $D/new10_u5_K32_s0.json ] || nice .venv/bin/studio eval --objects $N --trials 10 --seed 0 --workers 2 \
    --json $D/new10_u5_K32_s0.json > $D/new10_u5_K32_s0.log 2>&1
