#!/bin/bash
# The paper's other tables with the studio's default generalist since session 16 (u9,
# checkpoints/generalist), the paper's controller (session 17). `studio experiment` writes
# results/experiments/NAME.*; each table is copied to results/universe/wide_u9/exp_NAME_u9.*
# and results/experiments keeps its own tables.
# Fine-tuning: every held-out object below 9/10 at any of seeds 0-2
# (results/universe/wide_u9/heldout_u9_s{0,1,2}.json: automate-00417 8, automate-01041 7,
# automate-01129 8, doughnut 8, round-1 7).
set -e
cd "$(dirname "$0")/../../.."
export MUJOCO_GL=egl PYTHONUNBUFFERED=1
U=results/universe/wide_u9
for e in perturbation extreme_offset clearance finetune; do
  [ -f $U/exp_${e}_u9.json ] && continue
  extra=()
  [ $e = clearance ] && extra=(--workers 2)
  [ $e = finetune ] && extra=(--objects automate-00417,automate-01041,automate-01129,doughnut,round-1)
  .venv/bin/studio experiment $e "${extra[@]}" > $U/exp_${e}_u9.log 2>&1
  for x in json md png; do
    [ -f results/experiments/$e.$x ] && cp results/experiments/$e.$x $U/exp_${e}_u9.$x
  done
  git checkout -q -- results/experiments/$e.json results/experiments/$e.md results/experiments/$e.png 2>/dev/null || true
done
