#!/usr/bin/env bash
# Session 17: u10 = u9 (the shipped default) + steps on two new generators (held-far parts,
# wide-tight fits) mixed with u9's data (replay). RULE.md beside this file says how u10 is
# chosen. Resumable: every step is skipped when its output is complete; re-run after any stop.
set -euo pipefail
SNAP=${SNAP:-/work/snap17}
cd "$SNAP"
export MUJOCO_GL=egl PYTHONUNBUFFERED=1 PYTHONPATH=$SNAP
R=/work/runs/u10
U=/work/runs/universe
WD=/work/runs/wide
S=/work/main/.venv/bin/studio
RAND=(--object-colors random --cam-jitter-mm 1 --cam-jitter-deg 1)
W=(--workers 2)
U9=checkpoints/generalist.safetensors
U10=$R/u10/u10.safetensors
gen() { [[ -f $3/generate.json ]] || $S objects generate --n $1 --seed $2 --out $3 "${@:4}"; }
gen 50 9100 $R/objects_far --families held-far --ranges wide
gen 90 9200 $R/objects_tight --ranges wide-tight
mkdir -p $R/objects_train_all $R/results
for f in $R/objects_far/*.toml $R/objects_tight/*.toml; do ln -sf "$f" $R/objects_train_all/; done
echo "objects done $(date)"
ev() {  # ev NAME CKPT OBJECTS TRIALS SEED [extra...]
  local o=$R/results/$1.json
  [[ -f $o ]] || { $S eval --checkpoint $2 --objects $3 --trials $4 --seed $5 "${W[@]}" "${@:6}" --json $o.tmp > $R/results/$1.log 2>&1 && mv $o.tmp $o; }
}
$S collect dataset --objects $R/objects_train_all --scenes 1 --sweep 300 --wiggle 150 --out $R/d_new --seed 51 "${RAND[@]}" "${W[@]}" || echo "collection rc $? (units whose goal registration failed are listed above; the rest is kept)"
$S collect dataset --objects $R/objects_train_all --scenes 1 --sweep 0 --wiggle 80 --wiggle-rub-power 1 --wiggle-lift-to-move --out $R/d_new_topface --seed 52 "${RAND[@]}" "${W[@]}" || echo "collection rc $?"
echo "collection done $(date)"
mkdir -p $R/u10
[[ -f $R/u10/DONE ]] || { $S train --data $U/u6_paper $U/u6_universe $U/u6_topface $U/u6_round $U/u6_round_topface $WD/d_wide $WD/d_wide_topface $R/d_new $R/d_new_topface \
  --init $U9 --out $U10 \
  --steps ${STEPS:-4000} --batch 32 --lr 1e-4 --yaw-weight 4 --ckpt-every 250 --val-every 2000 --seed 31 \
  --precision bf16 --threads ${THREADS:-2} --fraction 0.9 && touch $R/u10/DONE; }
echo "train done $(date)"
E15=$(ls /work/main/results/external15/objects/*.toml | paste -sd, -)
E16=$(ls /work/main/results/external16/objects/*.toml | paste -sd, -)
ev ext16_u9_s1 $U9 $E16 10 1
for s in 0 1; do ev ext16_u10_s$s $U10 $E16 10 $s; done
for s in 0 1 2; do ev ext15_u10_s$s $U10 $E15 10 $s; done
for s in 0 1 2; do ev val_u10_s$s $U10 $U/objects_val 5 $s; done
for s in 0 1 2; do ev wideval_u10_s$s $U10 $WD/objects_val 5 $s; done
ev val_c01_u10_s0 $U10 $U/objects_val 5 0 --clearance-mm 0.1
echo "validation done $(date)"
[[ -f $R/CHOICE_MADE ]] || { echo "stop: write $R/CHOICE_MADE after reading the validation tables"; exit 0; }
E17=$(ls /work/main/results/external17/objects/*.toml | paste -sd, -)
for s in 0 1 2; do ev heldout_u10_s$s $U10 heldout 10 $s; ev ext17_u10_s$s $U10 $E17 10 $s; done
echo "record done $(date)"
