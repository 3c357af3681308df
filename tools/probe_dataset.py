"""How well a checkpoint fits a dataset's own samples: the slope of predicted against
true Δψ and the mean errors, by episode kind, on a fixed random subset (yaw statistics
over the samples whose yaw is observable: round pairs are left out).

    .venv/bin/python tools/probe_dataset.py CKPT DATASET_DIR [--n 80] [--seed 0]

Used to tell "the labels are wrong" from "the model does not learn yaw": a from-scratch
model that fits the yaw of a dataset shows the labels agree with the images.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def probe(ckpt: str, data: str, n: int = 80, seed: int = 0) -> dict:
    import torch

    from data.dataset import DeltaPoseDataset
    from policy.checkpoint import load_checkpoint
    from policy.rollout import PolicyPredictor, mean_delta

    torch.set_num_threads(2)
    pol, _ = load_checkpoint(ckpt)
    pred = PolicyPredictor(pol, seed=seed)
    ds = DeltaPoseDataset([data])
    idx = np.random.default_rng(seed).choice(len(ds), min(n, len(ds)), replace=False)
    P, T, K, Y = [], [], [], []
    for i in idx:
        it = ds[int(i)]
        im = it["images"].numpy().transpose(0, 2, 3, 1)
        P.append(mean_delta(pred(im[0], im[1]), 2))
        T.append(it["delta_p"].numpy())
        K.append(it["kind"])
        Y.append(it["yaw_observable"])
    P, T, K, Y = np.array(P), np.array(T), np.array(K), np.array(Y, bool)
    out = {"checkpoint": ckpt, "data": data, "n": int(len(idx)), "by_kind": {}}
    for k in sorted(set(K)):
        m = K == k
        if m.sum() < 4:
            continue
        row = {"n": int(m.sum()), "xy_mae_mm": round(float(1000 * np.hypot(*(P[m, :2] - T[m, :2]).T).mean()), 2)}
        m = m & Y  # yaw statistics over pairs whose yaw is observable (not round)
        if m.sum() < 4:
            out["by_kind"][k] = row
            continue
        out["by_kind"][k] = {**row, "n_yaw": int(m.sum()),
                             "yaw_slope": round(float(np.polyfit(T[m, 3], P[m, 3], 1)[0]), 3),
                             "yaw_mae_deg": round(float(np.degrees(np.abs(P[m, 3] - T[m, 3])).mean()), 2),
                             "true_yaw_std_deg": round(float(np.degrees(T[m, 3].std())), 2)}
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("ckpt")
    ap.add_argument("data")
    ap.add_argument("--n", type=int, default=80)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    print(json.dumps(probe(a.ckpt, a.data, a.n, a.seed)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
