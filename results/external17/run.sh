#!/usr/bin/env bash
# Zero-shot on 20 object files of real parts written from SPEC §3 alone by a third outside
# author (session 16; AUTHORING.md), never used for training or for any choice: the default
# (u9) and its predecessor u5, 10 trials per object, seeds 0, 1, 2. The session ran the same
# evaluations from results/universe/wide_u9/run16b.sh.
# Table: python results/external15/summarise.py "u5=results/external17/eval_u5_s?.json" "u9=results/external17/eval_u9_s?.json"
set -euo pipefail
cd "$(dirname "$0")/../.."
OBJ=$(ls results/external17/objects/*.toml | paste -sd, -)
for ck in u5 u9; do
  f=checkpoints/generalist.safetensors; [[ $ck == u5 ]] && f=checkpoints/generalist_u5.safetensors
  for s in 0 1 2; do
    o=results/external17/eval_${ck}_s$s.json
    [[ -f $o ]] && continue
    MUJOCO_GL=egl .venv/bin/studio eval --checkpoint $f --objects "$OBJ" --trials 10 --seed $s --workers 2 --json $o.tmp
    mv $o.tmp $o
  done
done
