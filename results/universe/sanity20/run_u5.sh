#!/bin/bash
# Session 20: u5 (checkpoints/generalist_u5, the default before session 16) on the 15
# held-out objects with the session-19 default controller (hold_while_descending), seeds
# 0-2, 10 trials per object, a new scene per (object, trial). Its paper-phase-3 tables are
# session 16's (results/universe/wide_u9/, "After the choice"). Reported only. Resumable.
set -e
cd "$(dirname "$0")/../../.."
export MUJOCO_GL=egl PYTHONUNBUFFERED=1
R=results/universe/sanity20
for s in 0 1 2; do
  out=$R/heldout_u5_s$s
  [ -f $out.json ] && continue
  .venv/bin/studio eval --checkpoint checkpoints/generalist_u5.safetensors --objects heldout --trials 10 --seed $s \
      --workers 2 --json $out.json.tmp > $out.log 2>&1 && mv $out.json.tmp $out.json
done
