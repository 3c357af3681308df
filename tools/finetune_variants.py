"""Fine-tune one object with several FinetuneConfig variants and evaluate each fine-tuned
file at the registered socket on more trial seeds than the one the table uses.

    MUJOCO_GL=egl .venv/bin/python tools/finetune_variants.py doughnut \
        '{"default": {}, "w30_r30": {"wiggle_fraction": 0.3, "rollout_fraction": 0.3}}' \
        --seeds 100,7,8 --work runs/ft_variants --json OUT
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from policy.checkpoint import load_checkpoint  # noqa: E402
from policy.finetune import FinetuneConfig, finetune  # noqa: E402
from policy.rollout import PolicyPredictor  # noqa: E402
from sim.objects import resolve_object  # noqa: E402
from policy.checkpoint import DEFAULT_CHECKPOINT
from policy.evaluate import run_eval  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("object")
    ap.add_argument("variants", help='JSON {name: {FinetuneConfig field: value}}')
    ap.add_argument("--init", default=str(DEFAULT_CHECKPOINT))
    ap.add_argument("--seeds", default="100,7,8", help="trial seeds; the first is FinetuneConfig.eval_seed")
    ap.add_argument("--work", default="runs/ft_variants")
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    spec = resolve_object(a.object)
    seeds = [int(s) for s in a.seeds.split(",")]
    rows = []
    for name, kw in json.loads(a.variants).items():
        cfg = FinetuneConfig(**{"skip_before": True, "eval_seed": seeds[0], **kw})
        work = Path(a.work) / name
        t = time.time()
        res = finetune(spec, a.init, work / f"{spec.name}.safetensors", work, cfg)
        pol, _ = load_checkpoint(work / f"{spec.name}.safetensors")
        after = [res["after"]["successes"]]
        for seed in seeds[1:]:
            r, _ = run_eval([spec], cfg.eval_trials, controller="c2f", predictor=PolicyPredictor(pol, seed=seed),
                            seed=seed, socket_pose=res["socket_pose"])
            after.append(r[0]["successes"])
        rows.append({"variant": name, "config": kw, "after_by_seed": dict(zip(map(str, seeds), after)),
                     "after_total": sum(after), "trials": cfg.eval_trials * len(seeds),
                     "stage_wall_s": res["stage_wall_s"], "wall_s": round(time.time() - t, 1)})
        print(name, kw, after, sum(after), flush=True)
        if a.json:
            Path(a.json).write_text(json.dumps({"object": spec.name, "init": a.init, "seeds": seeds,
                                                "command": "tools/finetune_variants.py " + " ".join(sys.argv[1:]),
                                                "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
