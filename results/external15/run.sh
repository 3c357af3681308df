#!/usr/bin/env bash
# Zero-shot on 16 object files written from SPEC §3 alone by someone who had not seen the
# project's library, generator, tests or docs (session 15; never used for training or for any
# choice). The shipped default checkpoint, 10 trials per object, seeds 0, 1, 2.
set -euo pipefail
cd "$(dirname "$0")/../.."
for s in 0 1 2; do
  [[ -f results/external15/eval_seed$s.json ]] && continue
  MUJOCO_GL=egl .venv/bin/studio eval --objects "$(ls results/external15/objects/*.toml | paste -sd, -)" \
    --trials 10 --seed $s --json results/external15/eval_seed$s.json.tmp
  mv results/external15/eval_seed$s.json.tmp results/external15/eval_seed$s.json
done
