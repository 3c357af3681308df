#!/usr/bin/env bash
# Every issue-6 table after zero_shot, in the order the report uses, one after another
# (2 cores: running them side by side only slows each). Re-run after a crash: ablation
# checkpoints that finished are reused, the others resume from their last state.
#   EXPS   which experiments (default: all below)
#   DATA   pretraining data the ablations retrain on (default: runs/pretrain_data_v2)
#   STEPS  training steps per ablation checkpoint (default: 1000; the generalist had 6000)
set -uo pipefail
cd "$(dirname "$0")/.."
export MUJOCO_GL=egl
DATA=${DATA:-runs/pretrain_data_v2}
STEPS=${STEPS:-1000}
EXPS=${EXPS:-"ddim_steps controller_ablation clearance distractors model_ablation data_ablation"}
for e in $EXPS; do
  echo "== $e $(date -u +%FT%TZ)"
  .venv/bin/studio experiment "$e" --data "$DATA" --train-steps "$STEPS" || echo "!! $e failed ($?)"
done
echo "== done $(date -u +%FT%TZ)"
