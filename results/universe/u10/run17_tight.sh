#!/usr/bin/env bash
# Session 17, after u10 failed its rule: a diagnostic, not a candidate (declared before it
# ran): u10's recipe with only the wide-tight half of its new data (no held-far objects),
# scored on the same outside validation files, to tell which half cost u10 its 31 trials.
# Resumable like run17.sh.
set -euo pipefail
SNAP=${SNAP:-/work/snap17}
cd "$SNAP"
export MUJOCO_GL=egl PYTHONUNBUFFERED=1 PYTHONPATH=$SNAP
R=/work/runs/u10
U=/work/runs/universe
WD=/work/runs/wide
S=/work/main/.venv/bin/studio
W=(--workers 2)
U9=checkpoints/generalist.safetensors
UT=$R/u10t/u10t.safetensors
# the tight objects' units of u10's collection, hard-linked (no new collection)
for k in d_new d_new_topface; do
  t=${k/new/tight}; mkdir -p $R/$t
  for d in $R/$k/gen-9200-*; do [[ -e $R/$t/$(basename $d) ]] || cp -al "$d" $R/$t/; done
  cp -n $R/$k/RECIPE.json $R/$t/ || true
done
mkdir -p $R/u10t $R/results
[[ -f $R/u10t/DONE ]] || { $S train --data $U/u6_paper $U/u6_universe $U/u6_topface $U/u6_round $U/u6_round_topface $WD/d_wide $WD/d_wide_topface $R/d_tight $R/d_tight_topface \
  --init $U9 --out $UT \
  --steps ${STEPS:-4000} --batch 32 --lr 1e-4 --yaw-weight 4 --ckpt-every 250 --val-every 2000 --seed 31 \
  --precision bf16 --threads ${THREADS:-2} --fraction 0.9 && touch $R/u10t/DONE; }
echo "train done $(date)"
ev() {  # ev NAME CKPT OBJECTS TRIALS SEED
  local o=$R/results/$1.json
  [[ -f $o ]] || { $S eval --checkpoint $2 --objects $3 --trials $4 --seed $5 "${W[@]}" --json $o.tmp > $R/results/$1.log 2>&1 && mv $o.tmp $o; }
}
E15=$(ls /work/main/results/external15/objects/*.toml | paste -sd, -)
E16=$(ls /work/main/results/external16/objects/*.toml | paste -sd, -)
for s in 0 1; do ev ext16_u10t_s$s $UT $E16 10 $s; done
for s in 0 1 2; do ev ext15_u10t_s$s $UT $E15 10 $s; done
echo "diagnostic done $(date)"
