"""Where a policy's Δp is wrong: prediction error by true distance, and the slope of
predicted against true yaw, from the per-trial traces of a `studio eval` (or
`studio experiment`) JSON.

    .venv/bin/python tools/eval_diag.py results/experiments/zero_shot.json [--json OUT]

A yaw slope near 1 means the policy sees yaw; near 0 means it predicts Δψ ≈ 0 whatever
the truth (the controller then never corrects yaw and the plug jams on the lip).
"""
from __future__ import annotations

import argparse
import json
import math

import numpy as np

BINS_MM = [(0, 2), (2, 5), (5, 10), (10, 30), (30, 100)]


def diagnose(d: dict) -> dict:
    trials = d["variants"][0]["trials"] if "variants" in d else d["trials"]
    pred = np.array([p for t in trials for p in t["delta_p_pred"]], dtype=np.float64).reshape(-1, 4)
    true = np.array([p for t in trials for p in t["delta_p_true"]], dtype=np.float64).reshape(-1, 4)
    if len(pred) == 0:
        raise ValueError("no per-iteration traces in this JSON (oracle-only or empty run?)")
    r_mm = np.hypot(true[:, 0], true[:, 1]) * 1000
    e_xy = np.hypot(*(pred[:, :2] - true[:, :2]).T) * 1000
    e_z = np.abs(pred[:, 2] - true[:, 2]) * 1000
    e_yaw = np.degrees(np.abs(pred[:, 3] - true[:, 3]))
    rows = []
    for lo, hi in BINS_MM:
        m = (r_mm >= lo) & (r_mm < hi)
        if m.any():
            rows.append({"true_xy_mm": [lo, hi], "n": int(m.sum()), "median_xy_err_mm": round(float(np.median(e_xy[m])), 2),
                         "median_z_err_mm": round(float(np.median(e_z[m])), 2),
                         "median_yaw_err_deg": round(float(np.median(e_yaw[m])), 2),
                         "median_abs_true_yaw_deg": round(float(np.degrees(np.median(np.abs(true[m, 3])))), 2),
                         "median_abs_pred_yaw_deg": round(float(np.degrees(np.median(np.abs(pred[m, 3])))), 2)})
    has_yaw = np.abs(true[:, 3]) > 1e-9
    slope = float(np.polyfit(true[has_yaw, 3], pred[has_yaw, 3], 1)[0]) if has_yaw.sum() > 2 else math.nan
    return {"iterations": int(len(pred)), "by_distance": rows, "yaw_slope": round(slope, 3)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("json")
    ap.add_argument("--json-out", default=None)
    a = ap.parse_args(argv)
    out = diagnose(json.loads(open(a.json).read()))
    print(f"{out['iterations']} iterations; predicted-vs-true yaw slope {out['yaw_slope']}")
    print("| true ‖Δxy‖ mm | n | xy err mm | z err mm | yaw err ° | ‖true yaw‖ ° | ‖pred yaw‖ ° |")
    print("|---|---|---|---|---|---|---|")
    for r in out["by_distance"]:
        print(f"| {r['true_xy_mm'][0]}–{r['true_xy_mm'][1]} | {r['n']} | {r['median_xy_err_mm']} | {r['median_z_err_mm']} | "
              f"{r['median_yaw_err_deg']} | {r['median_abs_true_yaw_deg']} | {r['median_abs_pred_yaw_deg']} |")
    if a.json_out:
        open(a.json_out, "w").write(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
