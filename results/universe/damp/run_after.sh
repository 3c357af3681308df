#!/bin/bash
# After the choice (CHOICE.md), reported only: damp_reversals (the default since RULE2.md: reversals_to_damp=2) on the
# sets no choice is made on, against the session-20 default's tables of the same trials (the evaluation is
# deterministic per trial): the 15 held-out objects (u9 and v8), external20's test half,
# external17; then the paper's other tables through `studio experiment` (which use the
# default controller: run once damp_reversals is the default). Resumable.
set -e
cd "$(dirname "$0")/../../.."
export MUJOCO_GL=egl PYTHONUNBUFFERED=1
R=results/universe/damp
ev() {  # out checkpoint objects seed
  local out=$R/$1; [ -f $out.json ] && return 0
  .venv/bin/studio eval --checkpoint $2 --objects $3 --trials 10 --seed $4 --workers 2 \
      --c2f damp_reversals=true --c2f reversals_to_damp=2 --json $out.json.tmp > $out.log 2>&1 && mv $out.json.tmp $out.json
}
U9=checkpoints/generalist.safetensors
V8=checkpoints/paper_generalist.safetensors
# the first default (reversals_to_damp=1) ran the held-out objects and two seeds of the test
# half before the second replaced it (RULE2.md): heldout_u9_damp_s*, ext20test_u9_damp_s[01]
for s in 0 1 2; do ev heldout_u9_damp2_s$s $U9 heldout $s; done
for s in 0 1 2; do ev ext20test_u9_damp2_s$s $U9 results/external20/objects_test $s; done
for e in clearance perturbation extreme_offset; do
  [ -f $R/exp_${e}_damp2.json ] && continue
  extra=()
  [ $e = clearance ] && extra=(--workers 2)
  .venv/bin/studio experiment $e "${extra[@]}" > $R/exp_${e}_damp2.log 2>&1
  for x in json md png; do
    [ -f results/experiments/$e.$x ] && cp results/experiments/$e.$x $R/exp_${e}_damp2.$x
  done
  git checkout -q -- results/experiments/$e.json results/experiments/$e.md results/experiments/$e.png 2>/dev/null || true
done
for s in 0 1 2; do ev ext17_u9_damp2_s$s $U9 results/external17/objects $s; done
for s in 0 1 2; do ev heldout_v8_damp2_s$s $V8 heldout $s; done
