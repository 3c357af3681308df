#!/usr/bin/env bash
# Session 17, after u10 and the tight-only diagnostic (run17_tight.sh) both scored 692: a
# control, not a candidate (declared before it ran). u10's recipe on u9's own data only
# (no new objects): do 4,000 more steps as such cost the outside validation files, or does
# the tight-fit data? Same seeds and files. Resumable like run17.sh.
set -euo pipefail
SNAP=${SNAP:-/work/main}
cd "$SNAP"
export MUJOCO_GL=egl PYTHONUNBUFFERED=1 PYTHONPATH=$SNAP
R=/work/runs/u10
U=/work/runs/universe
WD=/work/runs/wide
S=/work/main/.venv/bin/studio
W=(--workers 2)
U9=checkpoints/generalist.safetensors
UC=$R/u10c/u10c.safetensors
mkdir -p $R/u10c $R/results
[[ -f $R/u10c/DONE ]] || { $S train --data $U/u6_paper $U/u6_universe $U/u6_topface $U/u6_round $U/u6_round_topface $WD/d_wide $WD/d_wide_topface \
  --init $U9 --out $UC \
  --steps ${STEPS:-4000} --batch 32 --lr 1e-4 --yaw-weight 4 --ckpt-every 250 --val-every 2000 --seed 31 \
  --precision bf16 --threads ${THREADS:-2} --fraction 0.9 && touch $R/u10c/DONE; }
echo "train done $(date)"
ev() {  # ev NAME CKPT OBJECTS TRIALS SEED
  local o=$R/results/$1.json
  [[ -f $o ]] || { $S eval --checkpoint $2 --objects $3 --trials $4 --seed $5 "${W[@]}" --json $o.tmp > $R/results/$1.log 2>&1 && mv $o.tmp $o; }
}
E15=$(ls /work/main/results/external15/objects/*.toml | paste -sd, -)
E16=$(ls /work/main/results/external16/objects/*.toml | paste -sd, -)
for s in 0 1; do ev ext16_u10c_s$s $UC $E16 10 $s; done
for s in 0 1 2; do ev ext15_u10c_s$s $UC $E15 10 $s; done
echo "control done $(date)"
