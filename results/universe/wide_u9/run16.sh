#!/usr/bin/env bash
# Session 16: u9 = u5 (the shipped default) + steps on a WIDE universe (sim.procedural
# RANGES["wide"]) mixed with u6's data (replay, so the standard universe is not forgotten).
# Resumable: every step is skipped when its output is complete; re-run after any stop.
set -euo pipefail
SNAP=${SNAP:-/work/snap16}
cd "$SNAP"
export MUJOCO_GL=egl PYTHONUNBUFFERED=1 PYTHONPATH=$SNAP
R=/work/runs/wide
U=/work/runs/universe
S=/work/main/.venv/bin/studio
RAND=(--object-colors random --cam-jitter-mm 1 --cam-jitter-deg 1)
W=(--workers 2)
gen() { [[ -f $3/generate.json ]] || $S objects generate --ranges wide --n $1 --seed $2 --out $3 "${@:4}"; }
gen 20 7100 $R/objects_val
gen 150 7000 $R/objects_train
gen 30 7200 $R/objects_train_gr --families gear,round
mkdir -p $R/objects_train_all
for f in $R/objects_train/*.toml $R/objects_train_gr/*.toml; do ln -sf "$f" $R/objects_train_all/; done
echo "objects done $(date)"
mkdir -p $R/results
ev() {  # ev NAME CKPT OBJECTS TRIALS SEED
  local o=$R/results/$1.json
  [[ -f $o ]] || { $S eval --checkpoint $2 --objects $3 --trials $4 --seed $5 "${W[@]}" --json $o.tmp > $R/results/$1.log 2>&1 && mv $o.tmp $o; }
}
for s in 0 1 2; do ev wideval_u5_s$s checkpoints/generalist.safetensors $R/objects_val 5 $s; done
echo "u5 wide val done $(date)"
$S collect dataset --objects $R/objects_train_all --scenes 1 --sweep 300 --wiggle 150 --out $R/d_wide --seed 41 "${RAND[@]}" "${W[@]}" || echo "collection rc $? (units whose goal registration failed are listed above; the rest is kept)"
$S collect dataset --objects $R/objects_train_all --scenes 1 --sweep 0 --wiggle 80 --wiggle-rub-power 1 --wiggle-lift-to-move --out $R/d_wide_topface --seed 42 "${RAND[@]}" "${W[@]}" || echo "collection rc $?"
echo "collection done $(date)"
mkdir -p $R/u9
[[ -f $R/u9/DONE ]] || { $S train --data $U/u6_paper $U/u6_universe $U/u6_topface $U/u6_round $U/u6_round_topface $R/d_wide $R/d_wide_topface \
  --init checkpoints/generalist.safetensors --out $R/u9/u9.safetensors \
  --steps ${STEPS:-4000} --batch 32 --lr 1e-4 --yaw-weight 4 --ckpt-every 250 --val-every 2000 --seed 29 \
  --precision bf16 --threads ${THREADS:-2} --fraction 0.9 && touch $R/u9/DONE; }
echo "train done $(date)"
U9=$R/u9/u9.safetensors
for s in 0 1 2; do ev wideval_u9_s$s $U9 $R/objects_val 5 $s; done
for s in 0 1 2; do ev val_u9_s$s $U9 $U/objects_val 5 $s; done
echo "val done $(date)"
