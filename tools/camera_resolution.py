"""How many pixels a 1 mm step of the plug tip moves in each wrist view, at contact height
over a seated goal, for a few camera settings (the measurement behind the 60° default),
and what 4x MSAA costs per render of both views (median of 100, same run).

    MUJOCO_GL=egl .venv/bin/python tools/camera_resolution.py [--object NAME]
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def px_per_mm(name: str, fovy: float, size: int) -> list[dict]:
    from sim.objects import resolve_object
    from sim.scene import WorkcellConfig
    from sim.workcell import Workcell

    wc = Workcell(resolve_object(name), WorkcellConfig(cam_fovy_deg=fovy, image_size=size), seed=0)
    wc.randomize(np.random.default_rng(0))
    p = wc.goal_true().copy()
    p[2] += wc.depth_m                      # tip on the socket's top face
    wc.teleport(p)
    m, d = wc.model, wc.data
    out = []
    for ci in range(m.ncam):
        pos, R = d.cam_xpos[ci], d.cam_xmat[ci].reshape(3, 3)
        f = size / 2 / math.tan(math.radians(m.cam_fovy[ci]) / 2)

        def proj(X):
            c = R.T @ (X - pos)
            return np.array([f * c[0] / -c[2], f * c[1] / -c[2]])
        tip = p[:3].copy()
        a = proj(tip)
        out.append({"camera": ci, "distance_cm": round(float(np.linalg.norm(tip - pos)) * 100, 1),
                    "px_per_mm_x": round(float(np.linalg.norm(proj(tip + [1e-3, 0, 0]) - a)), 2),
                    "px_per_mm_y": round(float(np.linalg.norm(proj(tip + [0, 1e-3, 0]) - a)), 2)})
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--object", default="automate-00417")
    a = ap.parse_args(argv)
    for fovy, size in [(90, 96), (60, 96), (60, 128), (45, 128)]:
        print(json.dumps({"fovy_deg": fovy, "image_px": size, "views": px_per_mm(a.object, fovy, size)}))
    print(json.dumps({"render_both_views_ms": {f"msaa{k}": render_ms(a.object, k) for k in (0, 4)}}))
    return 0


def render_ms(name: str, offsamples: int, n: int = 100) -> float:
    import time

    from sim.objects import resolve_object
    from sim.scene import WorkcellConfig
    from sim.workcell import Workcell

    wc = Workcell(resolve_object(name), WorkcellConfig(cam_offsamples=offsamples), seed=0)
    wc.randomize(np.random.default_rng(0))
    wc.teleport(wc.goal_true() + np.array([0.004, 0.0, wc.depth_m + 0.002, 0.0]))
    wc.render()
    ts = []
    for _ in range(n):
        t = time.perf_counter()
        wc.render()
        ts.append(time.perf_counter() - t)
    return round(1000 * float(np.median(ts)), 3)


if __name__ == "__main__":
    raise SystemExit(main())
