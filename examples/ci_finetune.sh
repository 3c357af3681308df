#!/usr/bin/env bash
# CI example: serve the studio headless, register a goal, fine-tune on the object,
# evaluate the fine-tuned policy, and fail when its success rate is too low.
#
#   OBJECT=type-c MIN_SUCCESS=0.7 bash examples/ci_finetune.sh
#
# Environment (all optional):
#   OBJECT       library name or path to a .toml object file   (default: rectangle)
#   CHECKPOINT   generalist checkpoint to start from           (default: checkpoints/generalist.safetensors)
#   SIM_MINUTES  simulated minutes of targeted data            (default: 4)
#   STEPS        fine-tuning steps                             (default: 600)
#   TRIALS       evaluation trials after fine-tuning           (default: 10)
#   MIN_SUCCESS  required success rate, 0..1                   (default: 0.7)
#   PORT         API port                                      (default: a free one)
#   DATA_DIR     studio data folder                            (default: a temp dir)
#   STUDIO       the studio command                            (default: .venv/bin/studio or studio)
#
# Exit status: 0 = success rate >= MIN_SUCCESS, 1 = below it, 2 = the pipeline failed.
# Prints the fine-tune before/after table and the evaluation result as JSON lines.
set -euo pipefail
cd "$(dirname "$0")/.."

OBJECT=${OBJECT:-rectangle}
CHECKPOINT=${CHECKPOINT:-checkpoints/generalist.safetensors}
SIM_MINUTES=${SIM_MINUTES:-4}
STEPS=${STEPS:-600}
TRIALS=${TRIALS:-10}
MIN_SUCCESS=${MIN_SUCCESS:-0.7}
STUDIO=${STUDIO:-$( [[ -x .venv/bin/studio ]] && echo .venv/bin/studio || echo studio )}
PY=${PY:-python3}
PORT=${PORT:-$($PY -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')}
DATA_DIR=${DATA_DIR:-$(mktemp -d)}
API=http://127.0.0.1:$PORT
INIT=$(basename "$CHECKPOINT" .safetensors | tr 'A-Z.' 'a-z-')

[[ -f $CHECKPOINT ]] || { echo "ci_finetune: no checkpoint at $CHECKPOINT" >&2; exit 2; }

"$STUDIO" serve --headless --host 127.0.0.1 --api-port "$PORT" --object "$OBJECT" \
  --checkpoint "$CHECKPOINT" --data-dir "$DATA_DIR" >"$DATA_DIR/serve.log" 2>&1 &
SERVER=$!
trap 'kill $SERVER 2>/dev/null || true; wait $SERVER 2>/dev/null || true' EXIT

json() { $PY -c "import json,sys; d=json.load(sys.stdin); print($1)"; }
post() { curl -sS -f -X POST -H 'content-type: application/json' -d "$2" "$API$1"; }

for _ in $(seq 1 60); do curl -sf "$API/api/health" >/dev/null && break; sleep 1; done
curl -sf "$API/api/health" >/dev/null || { echo "ci_finetune: studio did not start" >&2; cat "$DATA_DIR/serve.log" >&2; exit 2; }

# 1. register the goal (scripted guided insertion; the simulator reports its error)
GOAL=$(post /api/goal '{"mode": "auto"}') || { echo "ci_finetune: goal registration failed" >&2; exit 2; }
echo "goal: $(echo "$GOAL" | json '{"error_mm": d["error_mm"], "error_deg": d["error_deg"]}')"

# wait for a job to end; print its final JSON; non-zero unless it succeeded
wait_job() {
  local id=$1 state=queued
  while [[ $state == queued || $state == running ]]; do
    sleep 2
    J=$(curl -sf "$API/api/jobs/$id")
    state=$(echo "$J" | json 'd["state"]')
    echo "  $id: $state $(echo "$J" | json 'd["progress"]["stage"], str(d["progress"]["done"]) + "/" + str(d["progress"]["total"])')" >&2
  done
  [[ $state == succeeded ]] || { echo "ci_finetune: job $id $state: $(echo "$J" | json 'd["error"]')" >&2; return 1; }
}

# 2. fine-tune (collect around the goal, train from the generalist, evaluate before/after)
FT=$(post /api/jobs "{\"kind\": \"finetune\", \"params\": {\"init\": \"$INIT\", \"out\": \"ci-ft\", \
  \"sim_minutes\": $SIM_MINUTES, \"steps\": $STEPS, \"eval_trials\": $TRIALS, \"load_after\": false}}" | json 'd["id"]')
wait_job "$FT" || exit 2
echo "finetune: $(echo "$J" | json 'json.dumps({k: d["result"][k] for k in ("before", "after", "stage_wall_s")})')"

# 3. evaluate the fine-tuned checkpoint on fresh seeds
EV=$(post /api/jobs "{\"kind\": \"eval\", \"params\": {\"checkpoint\": \"ci-ft\", \"trials\": $TRIALS, \"seed\": 7}}" | json 'd["id"]')
wait_job "$EV" || exit 2
RATE=$(echo "$J" | json 'd["result"]["success_rate"]')
echo "eval: $(echo "$J" | json 'json.dumps({k: d["result"][k] for k in ("trials", "successes", "success_rate")})')"

# 4. gate
if $PY -c "import sys; sys.exit(0 if float('$RATE') >= float('$MIN_SUCCESS') else 1)"; then
  echo "ci_finetune: PASS success rate $RATE >= $MIN_SUCCESS"
else
  echo "ci_finetune: FAIL success rate $RATE < $MIN_SUCCESS"; exit 1
fi
