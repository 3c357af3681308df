#!/bin/bash
# After the choice (RULE.md), reported only: the 15 held-out objects zero-shot with the new
# default (hold) and with the paper's phase 3 (paper), seeds 0-2 paired; then the paper's
# other tables through `studio experiment` with the new default. Resumable.
set -e
cd "$(dirname "$0")/../../.."
export MUJOCO_GL=egl PYTHONUNBUFFERED=1
R=results/universe/hold_descend
for s in 0 1 2; do
  for v in hold:true paper:false; do
    n=${v%%:*}; out=$R/heldout_${n}_s$s
    [ -f $out.json ] && continue
    .venv/bin/studio eval --objects heldout --trials 10 --seed $s --c2f hold_while_descending=${v##*:} \
        --workers 2 --json $out.json.tmp > $out.log 2>&1 && mv $out.json.tmp $out.json
  done
done
# `studio experiment` writes results/experiments/NAME.*: each table is copied here, and
# results/experiments keeps its committed tables.
for e in clearance perturbation extreme_offset; do
  [ -f $R/exp_${e}_hold.json ] && continue
  extra=()
  [ $e = clearance ] && extra=(--workers 2)
  .venv/bin/studio experiment $e "${extra[@]}" > $R/exp_${e}_hold.log 2>&1
  for x in json md png; do
    [ -f results/experiments/$e.$x ] && cp results/experiments/$e.$x $R/exp_${e}_hold.$x
  done
  git checkout -q -- results/experiments/$e.json results/experiments/$e.md results/experiments/$e.png 2>/dev/null || true
done
