"""Workcell benchmarks (issue 2). Prints one JSON object.

- physics: mj_step/s of the full workcell with the plug pushed into the socket (contact)
  against the arm-only model (same robot and plug, nothing to touch) in the same run;
- rendering: wall time for both wrist views at 96, 128 and 224 px;
- IK: warm (previous solution as seed, target moved 1 mm) and cold (from Q_NOMINAL) solves.

Usage: .venv/bin/python bench/bench_workcell.py [--object rectangle] [--repeats 3]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import time

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported

import mujoco
import numpy as np

from sim import panda
from sim.guided import guided_insertion
from sim.objects import resolve_object
from sim.regions import SweepBox
from sim.scene import WorkcellConfig, build_mjcf
from sim.workcell import Workcell


def steps_per_s(m, d, n) -> float:
    t = time.perf_counter()
    mujoco.mj_step(m, d, nstep=n)
    return n / (time.perf_counter() - t)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--object", default="rectangle")
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    spec = resolve_object(a.object)
    wc = Workcell(spec)
    rng = np.random.default_rng(0)
    wc.randomize(rng)
    res = guided_insertion(wc, rng)
    assert res.inserted
    # Keep pushing down in the hole so every step has active contacts.
    wc.data.ctrl[:7] = wc.kin.solve(wc.goal_true() - [0, 0, 0.004, 0], wc.q_cmd).q
    ncon = wc.data.ncon
    arm = mujoco.MjModel.from_xml_string(build_mjcf(spec, WorkcellConfig(), arm_only=True))
    darm = mujoco.MjData(arm)
    darm.qpos[:7] = wc.data.qpos[wc.ids.arm_qadr]
    n = 20000
    contact, free = [], []
    for _ in range(a.repeats):   # interleaved: both see the same machine noise
        contact.append(steps_per_s(wc.model, wc.data, n))
        free.append(steps_per_s(arm, darm, n))
    out = {"machine": platform.processor() or platform.machine(), "object": spec.name,
           "physics": {"workcell_contact_steps_per_s": round(float(np.median(contact))),
                       "arm_only_steps_per_s": round(float(np.median(free))),
                       "contact_over_arm_only": round(float(np.median(contact) / np.median(free)), 3),
                       "contacts_at_start": int(ncon), "timestep_s": wc.model.opt.timestep}}
    box = SweepBox()
    poses = [box.sample(wc.goal_true(), rng) for _ in range(20)]
    render = {}
    for size in (96, 128, 224):
        wc.render(size)   # warm up the context
        times = []
        for p in poses:
            wc.teleport(p)
            t = time.perf_counter()
            wc.render(size)
            times.append(time.perf_counter() - t)
        render[f"{size}px_both_views_ms"] = round(1000 * float(np.median(times)), 3)
    out["render"] = render
    kin = wc.kin
    cold, warm, iters = [], [], []
    q = panda.Q_NOMINAL
    for p in poses * 5:
        t = time.perf_counter()
        r = kin.solve(p, panda.Q_NOMINAL)
        cold.append(time.perf_counter() - t)
        p2 = p + np.array([0.001, 0.0, -0.001, 0.002])
        t = time.perf_counter()
        r2 = kin.solve(p2, r.q)
        warm.append(time.perf_counter() - t)
        iters.append(r2.iterations)
    out["ik"] = {"cold_ms": round(1000 * float(np.median(cold)), 4),
                 "warm_ms": round(1000 * float(np.median(warm)), 4),
                 "warm_iterations_median": float(np.median(iters))}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
