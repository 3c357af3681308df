#!/usr/bin/env bash
# One-click fine-tuning (the CLI's `studio finetune`, FinetuneConfig defaults) of every outside
# file below 27/30 at zero-shot (results/external15/eval_seed*.json), weakest first, then the
# fine-tuned checkpoint over 30 scenes each (seeds 0, 1, 2: the socket moves per trial).
# Resumable: finished JSONs are skipped. Checkpoints go to runs/ (not committed).
set -euo pipefail
cd "$(dirname "$0")/../.."
out=results/external15/finetune
mkdir -p "$out" runs/external15
for o in gear-12 dc-barrel-jack pipe-fitting-28 banana-plug t-slot sd-card-corner stick-3x24 xlr-keyed; do
  f=results/external15/objects/$o.toml
  ck=runs/external15/ft-$o.safetensors
  if [[ ! -f $out/$o.json ]]; then
    MUJOCO_GL=egl .venv/bin/studio finetune --object "$f" --out "$ck" --work-dir runs/external15/work-$o \
      --json "$out/$o.json.tmp" > "$out/$o.log" 2>&1
    mv "$out/$o.json.tmp" "$out/$o.json"
  fi
  for s in 0 1 2; do
    e=$out/${o}_after_seed$s.json
    [[ -f $e ]] && continue
    MUJOCO_GL=egl .venv/bin/studio eval --objects "$f" --checkpoint "$ck" --trials 10 --seed $s --json "$e.tmp" > /dev/null 2>&1
    mv "$e.tmp" "$e"
  done
done
