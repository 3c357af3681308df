"""Where the policy's failed trials end, from an eval JSON's per-trial records (no sim).

    python tools/failure_modes.py results/universe/heldout_u1_s*.json --out results/universe/failure_modes_u1.json

For every trial: the last iteration's true Δp (the plug tip relative to the goal: Δz < 0 =
above the seated pose, mm), and over the iterations in contact range (true Δz within
[-15, 0] mm: resting on the socket or in the hole) the policy's lateral error
|Δxy_pred - Δxy_true| and its Δz bias (pred - true), mm. Grouped by object and outcome.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
from collections import defaultdict
from pathlib import Path


def trial_stats(t: dict) -> dict:
    pred = [[x * 1000.0 for x in p[:3]] for p in t["delta_p_pred"]]
    true = [[x * 1000.0 for x in q[:3]] for q in t["delta_p_true"]]
    near = [(p, q) for p, q in zip(pred, true) if -15.0 <= q[2] <= 0.0]
    lat = [((p[0] - q[0]) ** 2 + (p[1] - q[1]) ** 2) ** 0.5 for p, q in near]
    dz = [p[2] - q[2] for p, q in near]
    last = true[-1] if true else [float("nan")] * 3
    return {"success": bool(t["success"]), "last_true_dxy_mm": round((last[0] ** 2 + last[1] ** 2) ** 0.5, 2),
            "last_true_dz_mm": round(last[2], 2), "near_iters": len(near),
            "near_lateral_err_mm": round(statistics.median(lat), 2) if lat else None,
            "near_dz_bias_mm": round(statistics.median(dz), 2) if dz else None}


def med(xs):
    xs = [x for x in xs if x is not None]
    return round(statistics.median(xs), 2) if xs else None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("evals", nargs="+")
    ap.add_argument("--out")
    a = ap.parse_args()
    groups: dict[tuple[str, bool], list[dict]] = defaultdict(list)
    for f in a.evals:
        for t in json.loads(Path(f).read_text())["trials"]:
            groups[(t["object"], bool(t["success"]))].append(trial_stats(t))
    rows = []
    for (obj, ok), ts in sorted(groups.items()):
        rows.append({"object": obj, "outcome": "success" if ok else "fail", "trials": len(ts),
                     "median_last_true_dxy_mm": med([t["last_true_dxy_mm"] for t in ts]),
                     "median_last_true_dz_mm": med([t["last_true_dz_mm"] for t in ts]),
                     "median_near_lateral_err_mm": med([t["near_lateral_err_mm"] for t in ts]),
                     "median_near_dz_bias_mm": med([t["near_dz_bias_mm"] for t in ts])})
    for ok in (True, False):
        ts = [t for (o, s), v in groups.items() if s == ok for t in v]
        rows.append({"object": "ALL", "outcome": "success" if ok else "fail", "trials": len(ts),
                     "median_last_true_dxy_mm": med([t["last_true_dxy_mm"] for t in ts]),
                     "median_last_true_dz_mm": med([t["last_true_dz_mm"] for t in ts]),
                     "median_near_lateral_err_mm": med([t["near_lateral_err_mm"] for t in ts]),
                     "median_near_dz_bias_mm": med([t["near_dz_bias_mm"] for t in ts])})
    out = {"evals": a.evals, "rows": rows}
    for r in rows:
        print(json.dumps(r))
    if a.out:
        sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
        from sim.files import atomic_write_json

        atomic_write_json(a.out, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
