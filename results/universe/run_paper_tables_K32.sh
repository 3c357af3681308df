#!/bin/bash
# The paper's other tables with the studio's default generalist as shipped since session 11
# (checkpoints/generalist: u5 weights, 32 diffusion samples per tick), the paper's controller.
# `studio experiment` writes results/experiments/NAME.*; each table is moved to
# results/universe/exp_NAME_u5K32.* (results/experiments keeps its own tables).
# Fine-tuning: every held-out object below 9/10 at any of seeds 0-2 with K = 32
# (results/universe/samples/heldout_u5_K32_s{0,1,2}.json: automate-00417 7, stick 8,
# automate-01041 8, round-1 8).
set -e
cd "$(dirname "$0")/../.."
export MUJOCO_GL=egl PYTHONUNBUFFERED=1
U=results/universe
for e in perturbation extreme_offset clearance finetune; do
  [ -f $U/exp_${e}_u5K32.json ] && continue
  extra=()
  [ $e = clearance ] && extra=(--workers 2)
  [ $e = finetune ] && extra=(--objects automate-00417,stick,automate-01041,round-1)
  nice .venv/bin/studio experiment $e "${extra[@]}" > $U/exp_${e}_u5K32.log 2>&1
  for x in json md png; do
    [ -f results/experiments/$e.$x ] && cp results/experiments/$e.$x $U/exp_${e}_u5K32.$x
  done
  git checkout -q -- results/experiments/$e.json results/experiments/$e.md results/experiments/$e.png 2>/dev/null || true
done
