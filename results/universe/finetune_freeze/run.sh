#!/usr/bin/env bash
# freeze_stages 0 vs 3 for one-click fine-tuning from u5, on the two weakest validation
# objects of u5 (zero-shot 9/20 and 12/20 over val seeds 0+1); waits for the eval run first.
set -uo pipefail
until grep -q "all done" /work/runs/universe/run12.log; do sleep 10; done
cd /work/main
export MUJOCO_GL=egl PYTHONUNBUFFERED=1
V=/work/runs/universe/objects_val
for obj in gen-2000-00016-round gen-2000-00018-round; do
  for fz in 0 3; do
    o=/work/runs/ft2/${obj}_fz$fz
    [[ -f $o.json ]] && continue
    echo "$(date +%T) $obj fz$fz load $(cut -d' ' -f1 /proc/loadavg)"
    /usr/bin/time -f "wall %e s" .venv/bin/studio finetune --object $V/$obj.toml --out $o/ft.safetensors --work-dir $o/work --freeze-stages $fz --json $o.json.tmp > $o.log 2>&1 && mv $o.json.tmp $o.json
    tail -3 $o.log
  done
done
echo all done
