#!/bin/bash
# Session 20: the fine-tuning table (Table III) with the session-19 default phase 3
# (hold_while_descending), from the shipped default checkpoints/generalist (u9). The
# objects: the two held-out objects below 9/10 at any of seeds 0-2 with the new default
# (automate-00417, doughnut: results/universe/hold_descend/heldout_hold_s*.json) plus the
# three of session 17's table (automate-01041, automate-01129, round-1) so the rows compare.
# Resumable (runs/finetune/NAME/finetune.json is reused for the same init and config).
set -e
cd "$(dirname "$0")/../../.."
export MUJOCO_GL=egl PYTHONUNBUFFERED=1
R=results/universe/finetune_hold
.venv/bin/studio experiment finetune --objects automate-00417,doughnut,automate-01041,automate-01129,round-1 \
    > $R/exp_finetune_hold.log 2>&1
for x in json md png; do
  [ -f results/experiments/finetune.$x ] && cp results/experiments/finetune.$x $R/exp_finetune_hold.$x
done
git checkout -q -- results/experiments/finetune.json results/experiments/finetune.md results/experiments/finetune.png 2>/dev/null || true
