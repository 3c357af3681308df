#!/bin/bash
# Tie-break after run.sh: K = 32 scored 186/200 against K = 8's 185/200 over validation seeds
# 0 + 1, a 1-trial margin inside the 10-trial tables' spread; one more validation seed (2) for
# both K decides (adopt K = 32 only if its total over seeds 0-2 is still higher). Held-out
# objects are run only after this choice.
set -euo pipefail
export MUJOCO_GL=egl PYTHONUNBUFFERED=1
S=.venv/bin/studio
VAL=${VAL:-/work/runs/universe/objects_val}
D=results/universe/samples
for K in 8 32; do
  s=2; o=$D/val_u5_K${K}_s$s.json
  [[ -f $o ]] || { $S eval --checkpoint checkpoints/generalist.safetensors --objects $VAL --trials 5 \
      --seed $s --samples $K --workers 2 --json $o.tmp > $D/val_u5_K${K}_s$s.log 2>&1 && mv $o.tmp $o; }
done
