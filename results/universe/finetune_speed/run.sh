#!/bin/bash
# One-click fine-tuning, faster? (issue 14: <= 60 s end to end with the same after-table).
# VALIDATION objects only: the two weakest of the 20 generator-seed-2000 objects with the
# shipped generalist (val_u5_K32_s{0,1,2}: gen-2000-00016-round 8/15, gen-2000-00018-round 9/15).
# Variants: the default (400 steps, 4 sim minutes), 200 steps, 200 steps + 2 sim minutes.
# Rule fixed before the runs: adopt the fastest variant whose after-table (10 trials at the
# registered socket) is >= the default's - 1 on each object and >= its total - 1.
set -e
cd "$(dirname "$0")/../../.."
export MUJOCO_GL=egl PYTHONUNBUFFERED=1
VAL=/work/runs/universe/objects_val
D=results/universe/finetune_speed
W=/work/runs/finetune_speed
for obj in gen-2000-00016-round gen-2000-00018-round; do
  for v in default:400:4 steps200:200:4 fast:200:2; do
    IFS=: read name steps mins <<< "$v"
    out=$D/${obj}_${name}
    [ -f $out.json ] && continue
    rm -rf $W/${obj}_${name}
    nice .venv/bin/studio finetune --object $VAL/$obj.toml --out $W/${obj}_${name}/ft.safetensors \
        --work-dir $W/${obj}_${name} --steps $steps --sim-minutes $mins --json $out.json > $out.log 2>&1
  done
done
