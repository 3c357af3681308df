#!/usr/bin/env bash
# One-click fine-tuning (the CLI's `studio finetune`, FinetuneConfig defaults) of outside files,
# then the fine-tuned checkpoint over 10 scenes per seed (the socket moves per trial).
#   bash results/external15/finetune.sh                     # external15's eight files below 27/30
#                                                           # at zero-shot, weakest first, seeds 0-2
#   SEEDS=0 bash results/external15/finetune.sh results/external17 usb-a ...   # another set
# Resumable: finished JSONs are skipped. Checkpoints go to runs/ (not committed).
set -euo pipefail
cd "$(dirname "$0")/../.."
set_dir=${1:-results/external15}
[[ $# -gt 0 ]] && shift
objs=("$@")
[[ ${#objs[@]} -gt 0 ]] || objs=(gear-12 dc-barrel-jack pipe-fitting-28 banana-plug t-slot sd-card-corner stick-3x24 xlr-keyed)
out=$set_dir/finetune
runs=runs/$(basename "$set_dir")
mkdir -p "$out" "$runs"
for o in "${objs[@]}"; do
  f=$set_dir/objects/$o.toml
  ck=$runs/ft-$o.safetensors
  if [[ ! -f $out/$o.json ]]; then
    MUJOCO_GL=egl .venv/bin/studio finetune --object "$f" --out "$ck" --work-dir "$runs/work-$o" \
      --json "$out/$o.json.tmp" > "$out/$o.log" 2>&1
    mv "$out/$o.json.tmp" "$out/$o.json"
  fi
  for s in ${SEEDS:-0 1 2}; do
    e=$out/${o}_after_seed$s.json
    [[ -f $e ]] && continue
    MUJOCO_GL=egl .venv/bin/studio eval --objects "$f" --checkpoint "$ck" --trials 10 --seed $s --json "$e.tmp" > /dev/null 2>&1
    mv "$e.tmp" "$e"
  done
done
