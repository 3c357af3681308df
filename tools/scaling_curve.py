"""The data-scaling curve at a fixed training budget: for each N, train from one shared start
on the paper objects' data plus the first N - 20 procedural objects of a seeded permutation
of the pool (so the sets are nested: the 50-object set holds the 20-object one), then
evaluate every point on the same validation objects. Resumable: a point whose checkpoint
is finished is not retrained (policy.train resumes an unfinished one from its last save),
and an evaluation whose JSON exists is not re-run.

    python tools/scaling_curve.py --paper DIR --pool DIR [DIR ...] --points 20,50,100,200 \
        --init checkpoints/paper_generalist.safetensors --steps 4000 --val-objects DIR \
        --seeds 0,1 --trials 5 --out results/universe/scaling_full --work runs/scaling18

Writes OUT/objects_nN.json (the objects of each point), OUT/train_nN.json (the training
summary) and OUT/val_nN_sS.json (`studio eval`'s JSON), then the plot and summary with
`tools/scaling_plot.py --dir OUT`.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def objects_of(d: Path) -> list[str]:
    """Object names with live episodes in dataset directory `d`, sorted."""
    from data.index import DatasetIndex

    with DatasetIndex(d, refresh=False) as ix:
        return sorted({row.object for row in ix.episodes()})


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--paper", required=True, help="dataset of the 20 paper training objects")
    ap.add_argument("--pool", nargs="+", required=True, help="datasets of procedural objects")
    ap.add_argument("--points", default="20,50,100,200")
    ap.add_argument("--init", required=True)
    ap.add_argument("--steps", type=int, default=4000)
    ap.add_argument("--lr", type=float, default=2e-4)
    ap.add_argument("--yaw-weight", type=float, default=2.0)
    ap.add_argument("--seed", type=int, default=41, help="training seed and the pool's permutation")
    ap.add_argument("--val-objects", required=True)
    ap.add_argument("--seeds", default="0,1", help="evaluation seeds")
    ap.add_argument("--trials", type=int, default=5)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", required=True)
    ap.add_argument("--work", required=True)
    a = ap.parse_args()
    out, work = Path(a.out), Path(a.work)
    out.mkdir(parents=True, exist_ok=True)
    work.mkdir(parents=True, exist_ok=True)
    paper = Path(a.paper)
    pool = [(Path(d), o) for d in a.pool for o in objects_of(Path(d))]
    order = np.random.default_rng(a.seed).permutation(len(pool))
    n_paper = len(objects_of(paper))
    points = [int(x) for x in a.points.split(",")]
    if max(points) - n_paper > len(pool):
        ap.error(f"--points {max(points)} needs {max(points) - n_paper} procedural objects; the pool has {len(pool)}")
    studio = str(Path(sys.executable).with_name("studio"))
    for n in points:
        chosen = [pool[i] for i in order[: n - n_paper]]
        keep = {o for _, o in chosen}
        (out / f"objects_n{n}.json").write_text(json.dumps(
            {"paper": str(paper), "procedural": [f"{d.name}/{o}" for d, o in chosen]}, indent=1))
        ckpt = work / f"n{n}.safetensors"
        summary = out / f"train_n{n}.json"
        if not summary.exists():
            from data.dataset import DeltaPoseDataset
            from policy.train import TrainConfig, train

            dirs = [paper, *sorted({d for d, _ in chosen})]
            keep |= set(objects_of(paper))
            ds = DeltaPoseDataset(dirs, filter=lambda row, keep=keep: row.object in keep)
            print(f"n={n}: {len(ds)} samples of {len({e.object for e in ds.episodes})} objects", flush=True)
            tcfg = TrainConfig(steps=a.steps, lr=a.lr, seed=a.seed, threads=a.threads, ckpt_every=250,
                               val_every=a.steps, renormalize=False, yaw_weight=a.yaw_weight)
            s = train(tcfg, None, ds, ckpt, init_ckpt=a.init)
            s = {k: v for k, v in s.items() if k != "val_history"}
            s["samples"] = len(ds)
            tmp = summary.with_suffix(".tmp")
            tmp.write_text(json.dumps(s, indent=1, default=str))
            os.replace(tmp, summary)
        for seed in a.seeds.split(","):
            js = out / f"val_n{n}_s{seed}.json"
            if js.exists():
                continue
            tmp = js.with_suffix(".part.json")
            subprocess.run([studio, "eval", "--checkpoint", str(ckpt), "--objects", a.val_objects,
                            "--trials", str(a.trials), "--seed", seed, "--workers", str(a.workers),
                            "--json", str(tmp)], check=True)
            os.replace(tmp, js)
    return 0


if __name__ == "__main__":
    sys.exit(main())
