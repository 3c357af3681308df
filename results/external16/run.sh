#!/usr/bin/env bash
# 21 edge-case object files written from SPEC §3 alone (session 15, a second outside author;
# the four the loader refused before 97942ed as that author first wrote them): guided
# insertion (`studio sim check`, seed 7) of each, then zero-shot with the shipped generalist,
# 10 trials, seed 0. Never used for training or for a choice. Resumable.
set -euo pipefail
cd "$(dirname "$0")/../.."
d=results/external16
if [[ ! -f $d/sim_check.jsonl ]]; then
  for f in $d/objects/*.toml; do
    MUJOCO_GL=egl .venv/bin/studio sim check --object "$f" --seed 7 --json 2>/dev/null | tail -n 1 >> $d/sim_check.jsonl.tmp || true
  done
  mv $d/sim_check.jsonl.tmp $d/sim_check.jsonl
fi
[[ -f $d/eval_seed0.json ]] || { MUJOCO_GL=egl .venv/bin/studio eval --objects "$(ls $d/objects/*.toml | paste -sd, -)" \
  --trials 10 --seed 0 --json $d/eval_seed0.json.tmp > $d/eval_seed0.log 2>&1 && mv $d/eval_seed0.json.tmp $d/eval_seed0.json; }
