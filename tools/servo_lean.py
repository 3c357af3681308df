"""How far short of a commanded hole a plug pressed onto the socket's top face stops, for a
few tracking gains of the arm (WorkcellConfig.track_gain) and the bare servo's push depth.

For each object and setting: 12 starts 2.5, 4 and 6 mm from the hole axis (4 directions),
lowered onto the top face, then one phase-3 move (0.4 s, the c2f timeout) to the true goal
with the tip commanded 5 mm lower. A row gives how many dropped in (tip 2 mm or more below the top face) and the remaining
lateral error of the others (mm). The measurement behind the `track_gain` default.

    MUJOCO_GL=egl .venv/bin/python tools/servo_lean.py [--objects A,B] [--json OUT]
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim.files import atomic_write_json  # noqa: E402

SETTINGS = {
    "bare servo (track_gain 0)": {"track_gain": 0.0},
    "bare servo, push 1.5 mm": {"track_gain": 0.0, "max_push_m": 0.0015},
    "bare servo, friction 0.2": {"track_gain": 0.0, "friction": 0.2},
    "bare servo, joint kp x2": {"track_gain": 0.0, "kp": "x2"},
    "track_gain 6, no dead band": {"track_gain": 6.0, "track_deadband_m": 0.0},
    "track_gain 10, no dead band": {"track_gain": 10.0, "track_deadband_m": 0.0},
    "track_gain 20, no dead band": {"track_gain": 20.0, "track_deadband_m": 0.0},
    "track_gain 20, dead band 1.5 mm (default)": {"track_gain": 20.0, "track_deadband_m": 0.0015},
}


def run(name: str, kw: dict) -> dict:
    from sim.objects import resolve_object
    from sim.scene import WorkcellConfig
    from sim.workcell import Workcell

    kw = dict(kw)
    if kw.get("kp") == "x2":
        kw["kp"] = tuple(2 * k for k in WorkcellConfig().kp)
    wc = Workcell(resolve_object(name), WorkcellConfig(**kw), seed=0)
    wc.randomize(np.random.default_rng(3))
    g = wc.goal_true()
    inserted, left = 0, []
    for off in (0.0025, 0.004, 0.006):
        for ang in (0.3, 1.9, 3.4, 5.0):
            p = g.copy()
            p[:2] += off * np.array([math.cos(ang), math.sin(ang)])
            p[2] += 0.02
            wc.teleport(p)
            wc.move_to(np.r_[p[:2], g[2] + 0.005, p[3]], timeout_s=1.0)
            q = wc.tcp_pose()
            wc.move_to(np.array([g[0], g[1], q[2] - 0.005, g[3]]), timeout_s=0.4)
            if wc.tcp_pose()[2] - g[2] < wc.depth_m - 0.002:     # in the hole by 2 mm or more
                inserted += 1
            else:
                left.append(round(1000 * math.hypot(*(wc.tcp_pose()[:2] - g[:2])), 2))
    return {"object": name, "inserted": inserted, "of": 12,
            "lateral_error_mm_not_inserted": left,
            "mean_error_mm_not_inserted": round(float(np.mean(left)), 2) if left else None}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--objects", default="automate-01041,round-1,key")
    ap.add_argument("--json", default="results/workcell/servo_lean.json")
    a = ap.parse_args()
    rows = []
    for label, kw in SETTINGS.items():
        for name in a.objects.split(","):
            r = {"setting": label, **run(name, kw)}
            rows.append(r)
            print(f"{label:44s} {name:16s} inserted {r['inserted']:2d}/12  "
                  f"others {r['mean_error_mm_not_inserted']} mm", flush=True)
    atomic_write_json(a.json, {"command": "MUJOCO_GL=egl .venv/bin/python tools/servo_lean.py "
                                          + " ".join(sys.argv[1:]), "rows": rows}, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
