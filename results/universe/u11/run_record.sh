#!/bin/bash
# Session 21, after CHOICE.md (u9 stays): u11 on external20's test half and the held-out objects, for the record only
# (declared not a candidate), session 20's controller as in its rule. Resumable.
set -e
cd "$(dirname "$0")/../../.."
export MUJOCO_GL=egl PYTHONUNBUFFERED=1
O=results/universe/u11
for s in 0 1 2; do
  out=$O/ext20test_u11_s$s; [ -f $out.json ] && continue
  .venv/bin/studio eval --checkpoint ${U11_RUNS:-/work/runs/u11}/u11.safetensors --objects results/external20/objects_test \
      --trials 10 --seed $s --workers 2 --c2f damp_reversals=false --json $out.json.tmp > $out.log 2>&1 && mv $out.json.tmp $out.json
done
for s in 0 1 2; do
  out=$O/heldout_u11_s$s; [ -f $out.json ] && continue
  .venv/bin/studio eval --checkpoint checkpoints/generalist_u11.safetensors --objects heldout \
      --trials 10 --seed $s --workers 2 --c2f damp_reversals=false --json $out.json.tmp > $out.log 2>&1 && mv $out.json.tmp $out.json
done
