#!/usr/bin/env bash
# Session 16, after run16.sh: the last validation table of the rule (0.1 mm), then, after the
# choice, the record: held-out library objects and the three sets of outside files.
set -euo pipefail
SNAP=${SNAP:-/work/snap16}
cd "$SNAP"
export MUJOCO_GL=egl PYTHONUNBUFFERED=1 PYTHONPATH=$SNAP
R=/work/runs/wide
U=/work/runs/universe
S=/work/main/.venv/bin/studio
W=(--workers 2)
U5=checkpoints/generalist.safetensors
U9=$R/u9/u9.safetensors
ev() {  # ev NAME CKPT OBJECTS TRIALS SEED [extra...]
  local o=$R/results/$1.json
  [[ -f $o ]] || { $S eval --checkpoint $2 --objects $3 --trials $4 --seed $5 "${W[@]}" "${@:6}" --json $o.tmp > $R/results/$1.log 2>&1 && mv $o.tmp $o; }
}
ev val_c01_u9_s0 $U9 $U/objects_val 5 0 --clearance-mm 0.1
echo "validation done $(date)"
[[ -f $R/CHOICE_MADE ]] || { echo "stop: write $R/CHOICE_MADE after reading the validation tables"; exit 0; }
E17=$(ls /work/main/results/external17/objects/*.toml | paste -sd, -)
E15=$(ls /work/main/results/external15/objects/*.toml | paste -sd, -)
E16=$(ls /work/main/results/external16/objects/*.toml | paste -sd, -)
for s in 0 1 2; do ev heldout_u9_s$s $U9 heldout 10 $s; done
for s in 0 1; do ev ext17_u5_s$s $U5 $E17 10 $s; ev ext17_u9_s$s $U9 $E17 10 $s; done
ev ext16_u9_s0 $U9 $E16 10 0
for s in 0 1 2; do ev ext15_u9_s$s $U9 $E15 10 $s; done
ev ext17_u5_s2 $U5 $E17 10 2; ev ext17_u9_s2 $U9 $E17 10 2
echo "record done $(date)"
