"""`studio experiment NAME`: the paper's tables (the registry is studio.experiments)."""
from __future__ import annotations

import json
import sys


def cmd_experiment(a) -> int:
    from policy.finetune import FinetuneConfig
    from studio.experiments import EXPERIMENTS, OUT, run_experiment, run_finetune_table

    log = lambda m: print(m, file=sys.stderr, flush=True)
    if a.name == "finetune":
        OUT.mkdir(parents=True, exist_ok=True)
        out = run_finetune_table(checkpoint=a.checkpoint, steps=a.train_steps or FinetuneConfig.steps,
                                 trials=a.trials, objects=a.objects, yaw_weight=a.yaw_weight, log=log)
        print(json.dumps({"experiment": "finetune", "rows": out["rows"]}))
        return 0
    if a.name == "list":
        for k, e in EXPERIMENTS.items():
            print(f"{k:22s} {e.title}")
        print(f"{'finetune':22s} Fine-tuning of the objects below 9/10 in zero_shot (Table III)")
        return 0
    from contextlib import nullcontext

    from data.workers import WorkerError, cluster, local_actors, uses_ray
    from studio.cli.common import die
    from studio.cli.policy import workers_check

    workers_check(a)
    try:
        # One Ray connection for all the variants' evaluations (each starts its own actors;
        # locally this process is one of the workers, so the cluster needs one CPU less).
        ray_cpus = local_actors(a.workers, a.ray_address)
        with cluster(ray_cpus, a.ray_address) if uses_ray(a.workers, a.ray_address) else nullcontext():
            out = run_experiment(a.name, trials=a.trials, checkpoint=a.checkpoint, data=a.data,
                                 train_steps=a.train_steps or 1500, log=log, workers=a.workers,
                                 ray_address=a.ray_address)
    except WorkerError as e:
        die(str(e), 1)
    print(json.dumps({"experiment": a.name, "json": str(OUT / f"{a.name}.json"),
                      "variants": {v["label"]: f"{sum(r['successes'] for r in v['objects'])}/"
                                   f"{sum(r['trials'] for r in v['objects'])}" for v in out["variants"]}}))
    return 0


#: the top-level commands register() adds (studio.cli registers only the modules a command needs)
COMMANDS = ('experiment',)


def register(sub, groups) -> None:
    from studio.experiments import EXPERIMENTS

    s = sub.add_parser("experiment", help="reproduce one of the paper's tables (`list` shows them)")
    s.add_argument("name", choices=["list", "finetune", *EXPERIMENTS])
    s.add_argument("--objects", default=None, help="finetune: these objects instead of those below 9/10")
    s.add_argument("--trials", type=int, default=None)
    s.add_argument("--checkpoint", default=None)
    s.add_argument("--data", default="runs/pretrain_data", help="pretraining data (ablations retrain on it)")
    s.add_argument("--train-steps", type=int, default=None,
                   help="training steps per ablation checkpoint (default 1500; finetune: FinetuneConfig's)")
    s.add_argument("--yaw-weight", type=float, default=None,
                   help="finetune: weight of the Δψ loss term (default: FinetuneConfig's)")
    from studio.cli.policy import worker_flags

    worker_flags(s)     # the evaluations' trials on Ray workers (not the finetune table)
    s.set_defaults(fn=cmd_experiment)
