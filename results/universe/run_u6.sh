#!/usr/bin/env bash
# Session 10: u6 = u5 + steps on FRESH data: the first 100 of the 200 objects of a second
# universe (seed 5000), 2 scenes each; the paper objects, 2 new scenes; top-face and round-plug
# wiggle. Resumable: re-run after any stop. The record of what ran (paths of that machine:
# /work/stable a checkout of main, /work/runs/universe outside the repo); docs/RESULTS.md
# "Session 10". Run first (the first part of that session's script, before it was cut to 100
# objects for time):
#   studio objects generate --n 20 --seed 2000 --out $R/objects_val
#   studio objects generate --n 200 --seed 5000 --out $R/objects_u6
#   studio objects generate --n 24 --seed 6000 --out $R/objects_round6 --families round
#   $R/objects_round_u6 = links to sim/library/train/round-peg-*.toml, the symmetry-0 files of
#     objects_u6 and every file of objects_round6 (36)
#   $R/objects_u6_100 = links to the first 100 files of objects_u6 (sorted by name)
#   studio collect dataset --objects train --scenes 2 --sweep 500 --wiggle 200 --out $R/u6_paper \
#     --seed 31 --object-colors random --cam-jitter-mm 1 --cam-jitter-deg 1 --workers 2
set -euo pipefail
cd /work/stable
export MUJOCO_GL=egl PYTHONUNBUFFERED=1
R=/work/runs/universe
S=.venv/bin/studio
RAND=(--object-colors random --cam-jitter-mm 1 --cam-jitter-deg 1)
W=(--workers 2)
$S collect dataset --objects "$R/objects_u6_100" --scenes 2 --sweep 300 --wiggle 120 --out "$R/u6_universe" --seed 32 "${RAND[@]}" "${W[@]}"
TOP=(--sweep 0 --wiggle-rub-power 1 --wiggle-lift-to-move)
$S collect dataset --objects "$R/objects_round_u6" --scenes 1 --sweep 0 --wiggle 200 --out "$R/u6_round" --seed 34 "${RAND[@]}" "${W[@]}"
$S collect dataset --objects "$R/objects_u6_100" --scenes 1 --wiggle 100 --out "$R/u6_topface" --seed 33 "${TOP[@]}" "${RAND[@]}" "${W[@]}"
$S collect dataset --objects "$R/objects_round_u6" --scenes 1 --wiggle 150 --out "$R/u6_round_topface" --seed 35 "${TOP[@]}" "${RAND[@]}" "${W[@]}"
echo "collection done $(date)"
mkdir -p $R/u6
$S train --data "$R/u6_paper" "$R/u6_universe" "$R/u6_topface" "$R/u6_round" "$R/u6_round_topface" \
  --init checkpoints/generalist.safetensors --out "$R/u6/universe_u6.safetensors" \
  --steps 2500 --batch 32 --lr 1e-4 --yaw-weight 2 --ckpt-every 250 --val-every 1250 --seed 26 \
  --precision bf16 --threads ${THREADS:-2} --preload --fraction 0.85
echo "train done $(date)"
mkdir -p $R/results
for s in 0 1; do
  o=$R/results/val_u6_s$s.json
  [[ -f $o ]] || { $S eval --checkpoint $R/u6/universe_u6.safetensors --objects $R/objects_val --trials 5 --seed $s --workers 2 --json $o.tmp > $R/results/val_u6_s$s.log 2>&1 && mv $o.tmp $o; }
done
echo "val done $(date)"
for s in 0 1 2; do
  o=$R/results/heldout_u6_s$s.json
  [[ -f $o ]] || { $S eval --checkpoint $R/u6/universe_u6.safetensors --objects heldout --trials 10 --seed $s --workers 2 --json $o.tmp > $R/results/heldout_u6_s$s.log 2>&1 && mv $o.tmp $o; }
done
echo "all done $(date)"
