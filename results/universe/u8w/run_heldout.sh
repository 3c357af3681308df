#!/usr/bin/env bash
# Session 13, after the choice (u8w not shipped: 67 < 71 at 0.1 mm on validation): the held-out
# table of u8w for the record only, as for u6 in session 10. It changes no choice.
set -euo pipefail
cd "$(dirname "$0")/../../.."
export MUJOCO_GL=egl PYTHONUNBUFFERED=1
for s in 0 1 2; do
  o=results/universe/u8w/heldout_u8w_s$s.json
  [[ -f $o ]] || .venv/bin/studio eval --checkpoint /work/runs/universe/u8w/universe_u8w.safetensors --objects heldout \
      --trials 10 --seed $s --samples 32 --workers 2 --json $o 2> >(grep -v "eval:" > results/universe/u8w/heldout_u8w_s$s.log)
done
