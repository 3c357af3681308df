#!/usr/bin/env bash
# Session 19, after the choice of hold_while_descending on validation objects
# (results/universe/hold_descend/RULE.md): the default u9 with the new default phase 3 on the
# 20 outside files, seeds 0-2, beside run.sh's eval_u9_s*.json (the paper's phase 3; its
# held-out tables reproduce trial for trial today: results/universe/hold_descend/heldout_paper_s*).
# Table: python results/external15/summarise.py "u9=results/external17/eval_u9_s?.json" "u9 hold=results/external17/eval_u9hold_s?.json"
set -euo pipefail
cd "$(dirname "$0")/../.."
OBJ=$(ls results/external17/objects/*.toml | paste -sd, -)
for s in 0 1 2; do
  o=results/external17/eval_u9hold_s$s.json
  [[ -f $o ]] && continue
  MUJOCO_GL=egl .venv/bin/studio eval --objects "$OBJ" --trials 10 --seed $s --workers 2 \
      --c2f hold_while_descending=true --json $o.tmp > results/external17/eval_u9hold_s$s.log 2>&1
  mv $o.tmp $o
done
