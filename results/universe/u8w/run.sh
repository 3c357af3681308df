#!/usr/bin/env bash
# Session 13: u8w, the capacity lever (issue 13: "capacity"). u5's encoder widened 2x
# (width 32 -> 64, 5.0 M -> 14.6 M parameters) by tools/widen.py (Net2Net with GroupNorm
# kept exact: the widened checkpoint's samples match u5's to 0.001 mm), then trained on u6's
# 134,600 samples (as u7) with u5's last-stage settings (lr 1e-4, yaw weight 4), batch 32,
# bf16, 2 threads; --max-wall-s guards the session's time (the run is resumable).
# Rule fixed before the runs (VALIDATION objects only): ship u8w only if its validation total
# over seeds 0 + 1 (K = 32) is >= u5's 186 + 3 and its 0.1 mm validation score at seed 0 is
# >= u5's 71. The held-out set is run only after a choice.
set -euo pipefail
cd "$(dirname "$0")/../../.."
export MUJOCO_GL=egl PYTHONUNBUFFERED=1
R=/work/runs/universe
S=.venv/bin/studio
D=results/universe/u8w
mkdir -p $R/u8w
[[ -f $R/u8w/init_w64.safetensors ]] || .venv/bin/python tools/widen.py checkpoints/generalist.safetensors \
    --out $R/u8w/init_w64.safetensors --seed 0 > $D/widen.json
# steps reached by the last training call (the .train state stays after a finished run)
done_steps() { python3 -c "import json,sys; t=json.load(open(sys.argv[1]))['train_summary']; print(t['start_step'] + t['steps_run'])" "$1" 2>/dev/null || echo 0; }
[[ $(done_steps $R/u8w/universe_u8w.json) == 5000 ]] || \
$S train --data "$R/u6_paper" "$R/u6_universe" "$R/u6_topface" "$R/u6_round" "$R/u6_round_topface" \
  --init $R/u8w/init_w64.safetensors --out "$R/u8w/universe_u8w.safetensors" \
  --steps 5000 --batch 32 --lr 1e-4 --yaw-weight 4 --ckpt-every 250 --val-every 2500 --seed 28 \
  --precision bf16 --threads 2 --preload --fraction 0.85 --max-wall-s 4200 > $D/train.log 2>&1
# the committed record is the summary line, not the progress bars
tr '\r' '\n' < $D/train.log | grep '^{' | tail -1 > $D/train_summary.log || true
echo "train done $(date)"
[[ $(done_steps $R/u8w/universe_u8w.json) == 5000 ]] || { echo "training stopped early (wall limit): resume by re-running"; exit 0; }
for s in 0 1; do
  o=$D/val_u8w_s$s.json
  [[ -f $o ]] || nice $S eval --checkpoint $R/u8w/universe_u8w.safetensors --objects $R/objects_val --trials 5 \
      --seed $s --samples 32 --workers 2 --json $o > $D/val_u8w_s$s.log 2>&1
done
o=$D/val_c01_u8w_s0.json
[[ -f $o ]] || nice $S eval --checkpoint $R/u8w/universe_u8w.safetensors --objects $R/objects_val --trials 5 \
    --seed 0 --samples 32 --clearance-mm 0.1 --workers 2 --json $o > $D/val_c01_u8w_s0.log 2>&1
echo "val done $(date)"
