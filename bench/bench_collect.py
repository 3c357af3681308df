"""Sweep collection throughput (issue 3). Prints one JSON object.

Compares, in the same run and process, labelled sweep samples per wall-clock second of
`collect_sweep` (renders only when a frame is due at 15 Hz of simulated time, JPEG, MCAP)
against a naive loop that renders both views after every physics step and keeps the
frames that fall on the 15 Hz grid. Start-up (model build, goal registration) is
excluded from both. Target: >= 300 samples/s in one process.

Usage: .venv/bin/python bench/bench_collect.py [--samples 900] [--naive-samples 60]
"""
from __future__ import annotations

import argparse
import json
import os
import tempfile
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from data.collect import CollectConfig, collect_sweep  # noqa: E402
from data.episode import EpisodeWriter  # noqa: E402
from data.goal import register_auto  # noqa: E402
from data.sample import EpisodeMeta, Sample  # noqa: E402
from sim.objects import resolve_object  # noqa: E402
from sim.regions import SweepBox  # noqa: E402
from sim.workcell import Workcell  # noqa: E402


def naive(wc: Workcell, goal, n: int, out: str, hz: float = 15.0) -> float:
    rng = np.random.default_rng(1)
    box = SweepBox()
    g = np.asarray(goal.p_goal)
    meta = EpisodeMeta(object_name=wc.spec.name, symmetry=wc.symmetry, kind="sweep", p_goal=g,
                       T_world_socket=wc.socket_pose, hz=hz, image_size=(96, 96))
    got = 0
    t_next = wc.data.time
    t0 = time.perf_counter()
    with EpisodeWriter(os.path.join(out, "naive.mcap"), meta) as w:
        while got < n:
            target = box.sample(g, rng)
            target[2] = max(target[2], wc.socket_pose[2] + 0.03)
            q = wc.kin.solve(target, wc.q_cmd).q
            wc.data.ctrl[:7] = q
            for _ in range(300):                    # physics step by step, render each step
                mujoco.mj_step(wc.model, wc.data)
                a, b = wc.render()
                if wc.data.time >= t_next:
                    t_next += 1.0 / hz
                    w.add(Sample(t_sim=float(wc.data.time), T_world_tcp=wc.tcp_pose(), images=(a, b),
                                 contact=wc.in_contact()))
                    got += 1
                    if got >= n:
                        break
    return got / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--object", default="rectangle")
    ap.add_argument("--samples", type=int, default=900)
    ap.add_argument("--naive-samples", type=int, default=60)
    a = ap.parse_args()
    spec = resolve_object(a.object)
    wc = Workcell(spec)
    rng = np.random.default_rng(0)
    wc.randomize(rng)
    goal = register_auto(wc, rng)
    with tempfile.TemporaryDirectory() as tmp:
        rate_naive = naive(wc, goal, a.naive_samples, tmp)
        t0 = time.perf_counter()
        res = collect_sweep(wc, tmp + "/sweep", a.samples, goal, seed=1, cfg=CollectConfig(hz=15.0))
        rate = res["samples"] / (time.perf_counter() - t0)
    print(json.dumps({"object": spec.name, "image_size": wc.cfg.image_size, "hz_sim": 15.0,
                      "sweep_samples_per_s": round(rate, 1), "naive_samples_per_s": round(rate_naive, 1),
                      "speedup": round(rate / rate_naive, 2), "target_samples_per_s": 300,
                      "sim_realtime_factor": round(rate / 15.0, 1), "samples": res["samples"]}))


if __name__ == "__main__":
    main()
