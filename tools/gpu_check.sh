#!/bin/bash
# The GPU measurements of issue 14 in one go, for a machine with a CUDA GPU (none was
# available when this was written: no GPU figure in the docs comes from a guess).
#   bash tools/gpu_check.sh [OUT_DIR]     (default results/bench/gpu)
# Writes OUT_DIR/gpu_check.json: the policy tick and training throughput
# (bench/bench_policy.py --device cuda), a short `studio train --device cuda` run in fp32
# and bf16 (samples/s, validation error), `studio eval --device cuda`, and one-click
# fine-tuning end to end on the GPU (stage wall times; goal: training part < 60 s).
# Needs the project's .venv with a CUDA build of torch; ~10 minutes on one GPU.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-results/bench/gpu}
PY=${PY:-.venv/bin/python}
export MUJOCO_GL=${MUJOCO_GL:-egl} RAY_USAGE_STATS_ENABLED=0
mkdir -p "$OUT"
tmp=$(mktemp -d); trap 'rm -rf "$tmp"' EXIT
$PY -c "import torch, sys; sys.exit(0 if torch.cuda.is_available() else 'no CUDA device: torch ' + torch.__version__)"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader > "$OUT/gpu.txt" || true

echo "== policy tick + training throughput (bench_policy --device cuda)" >&2
$PY bench/bench_policy.py --device cuda > "$OUT/bench_policy_cuda.json"

echo "== data for the training runs (sweep + wiggle, 2 objects x 2 scenes)" >&2
$PY -m studio.cli collect dataset --objects rectangle,type-c --scenes 2 --sweep 400 --wiggle 100 \
    --out "$tmp/data" --workers 2 > "$OUT/collect.json"

for prec in fp32 bf16; do
  echo "== studio train --device cuda --precision $prec (300 steps, batch 64, width 64)" >&2
  $PY -m studio.cli train --data "$tmp/data" --out "$tmp/ck_$prec.safetensors" --device cuda --precision $prec \
      --steps 300 --batch 64 --width 64 --val-every 300 --ckpt-every 0 --preload | tail -1 > "$OUT/train_cuda_$prec.json"
done

echo "== studio eval --device cuda (shipped checkpoint, 2 objects x 5 trials)" >&2
$PY -m studio.cli eval --objects type-c,rectangle --trials 5 --device cuda --json "$OUT/eval_cuda.json" > /dev/null

echo "== one-click fine-tuning on the GPU (doughnut)" >&2
t0=$(date +%s.%N)
$PY -m studio.cli finetune --object doughnut --device cuda --out "$tmp/ft.safetensors" --json "$OUT/finetune_cuda.json" | tail -1
t1=$(date +%s.%N)

$PY - "$OUT" "$t0" "$t1" <<'PYEOF'
import json, sys
from pathlib import Path
out = Path(sys.argv[1]); t0, t1 = map(float, sys.argv[2:4])
r = {"gpu": (out / "gpu.txt").read_text().strip() if (out / "gpu.txt").exists() else None,
     "bench_policy": json.loads((out / "bench_policy_cuda.json").read_text()),
     "train": {p: json.loads((out / f"train_cuda_{p}.json").read_text()) for p in ("fp32", "bf16")},
     "eval_wall_s": json.loads((out / "eval_cuda.json").read_text())["config"]["wall_s"],
     "finetune": {"wall_s": round(t1 - t0, 1),
                  "stage_wall_s": json.loads((out / "finetune_cuda.json").read_text()).get("stage_wall_s")}}
(out / "gpu_check.json").write_text(json.dumps(r, indent=1) + "\n")
print(json.dumps({"train_samples_per_s": {p: r["train"][p].get("samples_per_s") for p in r["train"]},
                  "finetune": r["finetune"]}))
PYEOF
echo "wrote $OUT/gpu_check.json: commit it and put the figures in docs/SCALE.md" >&2
