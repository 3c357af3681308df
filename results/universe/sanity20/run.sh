#!/bin/bash
# Session 20: issue 13's side-by-side tables with the session-19 default controller
# (hold_while_descending) for both shipped checkpoints: the default (checkpoints/generalist,
# u9) and the paper-protocol generalist (checkpoints/paper_generalist, v8), at seeds 0-2,
# 10 trials per object, a new scene per (object, trial):
#   heldout  the 15 held-out objects (u9's tables are results/universe/hold_descend/heldout_hold_s*.json)
#   train    the 20 paper training objects (sanity: both were trained on them)
#   new10    ten procedural objects of generator seed 3000, used for neither training nor
#            validation (`studio objects generate --n 10 --seed 3000`)
# Reported only: no choice is made on these tables. Resumable (a finished JSON is kept).
set -e
cd "$(dirname "$0")/../../.."
export MUJOCO_GL=egl PYTHONUNBUFFERED=1
N=/work/runs/universe/objects_new
[ -d $N ] || .venv/bin/studio objects generate --n 10 --seed 3000 --out $N
R=results/universe/sanity20
for s in 0 1 2; do
  for c in u9:checkpoints/generalist.safetensors v8:checkpoints/paper_generalist.safetensors; do
    name=${c%%:*}; ck=${c#*:}
    for set in heldout train new10; do
      objs=$set; [ $set = new10 ] && objs=$N
      # u9 on held-out: session 19's tables (same code); seed 0 is re-run as a check that this
      # machine (an AVX2 CPU, session 19's had AVX-512) reproduces them
      [ $set = heldout ] && [ $name = u9 ] && [ $s != 0 ] && continue
      out=$R/${set}_${name}_s$s
      [ -f $out.json ] && continue
      .venv/bin/studio eval --checkpoint $ck --objects $objs --trials 10 --seed $s --workers 2 \
          --json $out.json.tmp > $out.log 2>&1 && mv $out.json.tmp $out.json
    done
  done
done
