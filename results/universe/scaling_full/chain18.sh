#!/usr/bin/env bash
# After run18.sh: the third evaluation seed for every point, then the fine-tune bench.
set -uo pipefail
while pgrep -f "tools/scaling_curve.py" >/dev/null; do sleep 10; done
cd /work/snap18
export MUJOCO_GL=egl PYTHONPATH=/work/snap18
/work/main/.venv/bin/python tools/scaling_curve.py --paper /work/runs/universe/u6_paper \
  --pool /work/runs/universe/u6_universe /work/runs/wide/d_wide --points 20,200,50,100 \
  --init checkpoints/paper_generalist.safetensors --steps 3000 --lr 2e-4 --yaw-weight 2 --seed 41 \
  --val-objects /work/runs/universe/objects_val --seeds 0,1,2 --trials 5 \
  --out /work/main/results/universe/scaling_full --work /work/runs/scaling18 > /work/runs/scaling18/run18_s2.log 2>&1
echo "scaling done $(date)" >> /work/runs/scaling18/chain.log
git -C /work/snap18 checkout -q --detach c8082343b175d00555f935cd10de37ba6587cbd3
/work/main/.venv/bin/python bench/bench_finetune.py --objects automate-00417,automate-01041,automate-01129,doughnut,round-1 \
  --out /work/main/results/bench/finetune_parallel_s18.json > /work/runs/scaling18/bench_ft.log 2>&1
echo "bench done $(date) rc=$?" >> /work/runs/scaling18/chain.log
