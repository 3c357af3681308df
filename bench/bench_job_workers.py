"""The live scene while an eval job runs on 1 and on 2 workers (issue 14): does a job's Ray
worker starve the studio's sim thread?

    .venv/bin/python bench/bench_job_workers.py [--seconds 15] [--repeat 2] [--controller oracle]

Starts `studio serve` (page + API, no browser) on free ports, registers a goal and keeps
the arm moving with teleop targets (as an operator would), then measures, in the same run:
the idle studio (the baseline), while an eval job of `workers: 1` runs, and while one of
`workers: 2` runs (its window starts once the Ray actor is running trials). Per window, from
the server's own counters: control ticks per wall second (target 100: one 10 ms tick per
10 ms), simulated seconds per wall second from /api/health (target 1.0), its worst 1 s
window, scene and camera publishes per second (targets 30 and 15), late-tick events (the
loop fell > 0.1 s behind), and the job's trials per second; plus the nice value of every
process of the studio's tree, and the machine's load (os.getloadavg). Prints one JSON object.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

import httpx  # noqa: E402
import numpy as np  # noqa: E402

from bench_studio import _move_in_circles, _pub_rates  # noqa: E402
from tools.studio_server import StudioServer, tiny_checkpoint  # noqa: E402

TICK_HZ, SCENE_HZ, CAMERA_HZ = 100.0, 30.0, 15.0     # StudioConfig: ctrl_dt 10 ms, scene_hz, camera_hz


def _load() -> dict:
    """The machine's load: 1 / 5 / 15 min averages (os.getloadavg) over its CPUs."""
    return {"loadavg": [round(x, 2) for x in os.getloadavg()], "cpus": os.cpu_count()}


def _tree(root_pid: int) -> list[dict]:
    """Every process under root_pid: pid, title (first word of its command line), nice, CPU s."""
    kids: dict[int, list[int]] = {}
    info: dict[int, dict] = {}
    for p in filter(str.isdigit, os.listdir("/proc")):
        try:
            stat = Path(f"/proc/{p}/stat").read_text()
            argv = Path(f"/proc/{p}/cmdline").read_bytes().decode(errors="replace").split("\0")
        except OSError:
            continue
        f = stat[stat.rindex(")") + 2:].split()
        ppid, nice = int(f[1]), int(f[16])
        cpu_s = (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")
        kids.setdefault(ppid, []).append(int(p))
        title = " ".join(Path(x).name if x.startswith("/") else x for x in argv[:3] if x)[:60]
        info[int(p)] = {"pid": int(p), "title": title,
                        "nice": nice, "cpu_s": round(cpu_s, 1)}
    out, todo = [], [root_pid]
    while todo:
        pid = todo.pop()
        if pid in info:
            out.append(info[pid])
        todo += kids.get(pid, [])
    return out


def _window(c: httpx.Client, seconds: float, job: str | None) -> dict:
    """The live scene's rates over `seconds` of wall time (and the job's trials per second)."""
    st0 = c.get("/api/state").json()["stats"]
    d0 = c.get(f"/api/jobs/{job}").json()["progress"]["done"] if job else 0
    samples = []                                         # (wall s, t_sim_total s)
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        samples.append((time.perf_counter(), c.get("/api/health").json()["t_sim_total"]))
        time.sleep(0.1)
    st1 = c.get("/api/state").json()["stats"]
    d1 = c.get(f"/api/jobs/{job}").json()["progress"]["done"] if job else 0
    w = np.array(samples)
    rate = (w[-1, 1] - w[0, 1]) / (w[-1, 0] - w[0, 0])
    worst = []                                           # sim s per wall s over each 1 s span
    for i in range(len(w)):
        j = np.searchsorted(w[:, 0], w[i, 0] + 1.0)
        if j < len(w):
            worst.append((w[j, 1] - w[i, 1]) / (w[j, 0] - w[i, 0]))
    pub = _pub_rates(st0, st1)
    return {"sim_s_per_wall_s": round(float(rate), 3), "worst_1s_sim_s_per_wall_s": round(float(min(worst)), 3),
            "ticks_per_s": pub["ticks_per_s"], "scene_pubs_per_s": pub["scene_pubs_per_s"],
            "camera_pubs_per_s": pub["camera_pubs_per_s"], "late_ticks_per_s": pub["late_ticks_per_s"],
            "job_trials_per_s": round((d1 - d0) / seconds, 2) if job else None}


def _eval_window(c: httpx.Client, s: StudioServer, params: dict, seconds: float) -> dict:
    job = c.post("/api/jobs", json={"kind": "eval", "params": params}).json()["id"]
    t0 = time.perf_counter()
    # the window starts once trials come (and, on 2 workers, once the actor runs them)
    while True:
        j = c.get(f"/api/jobs/{job}").json()
        actor = any(p["title"].startswith("ray::_Host.run") for p in _tree(s.proc.pid))
        if j["state"] not in ("queued", "running"):
            raise RuntimeError(f"the eval job ended before the window: {json.dumps(j)[:600]}")
        if j["progress"]["done"] > 0 and (params["workers"] == 1 or actor):
            break
        if time.perf_counter() - t0 > 180:
            raise RuntimeError("no trials (or no running actor) within 180 s")
        time.sleep(0.2)
    started_after_s = round(time.perf_counter() - t0, 1)
    tree = _tree(s.proc.pid)
    out = _window(c, seconds, job)
    c.post(f"/api/jobs/{job}/cancel")
    end = time.perf_counter()
    while c.get(f"/api/jobs/{job}").json()["state"] in ("queued", "running"):
        time.sleep(0.2)
    out.update(job_params=params, window_started_after_s=started_after_s,
               cancel_to_end_s=round(time.perf_counter() - end, 1),
               processes=[{k: p[k] for k in ("title", "nice")} for p in tree if p["pid"] != s.proc.pid],
               left_after_cancel=[p["title"] for p in _tree(s.proc.pid) if p["pid"] != s.proc.pid])
    return out


def _run(idle: dict, one: dict, two: dict, idle_after: dict) -> dict:
    def ratio(w: dict, k: str) -> float | None:
        base = (idle[k] + idle_after[k]) / 2
        return round(w[k] / base, 3) if base else None

    return {"load_1m": round(os.getloadavg()[0], 2), "idle": idle, "eval_workers_1": one, "eval_workers_2": two,
            "idle_after": idle_after,
            "vs_idle": {w: {k: ratio(v, k) for k in ("ticks_per_s", "sim_s_per_wall_s", "scene_pubs_per_s",
                                                      "camera_pubs_per_s")}
                        for w, v in (("eval_workers_1", one), ("eval_workers_2", two))}}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=15.0)
    ap.add_argument("--trials", type=int, default=500, help="per object: enough to outlast the window")
    ap.add_argument("--controller", default="oracle", choices=("oracle", "direct", "c2f"),
                    help="oracle: no policy; direct / c2f: a tiny untrained policy (torch in the workers)")
    ap.add_argument("--object", default="rectangle")
    ap.add_argument("--repeat", type=int, default=2, help="the four windows this many times")
    a = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench-job-workers-"))
    ckpt = tiny_checkpoint(tmp / "tiny.safetensors") if a.controller != "oracle" else None
    machine_before = _load()
    s = StudioServer(tmp, checkpoint=ckpt, extra=["--object", a.object]).wait()
    try:
        with httpx.Client(base_url=s.api, timeout=60, headers={"X-Studio-Client": "bench"}) as c:
            for _ in range(240):                         # a checkpoint loads in the background
                if c.get("/api/health").json()["policy"]["state"] != "loading":
                    break
                time.sleep(0.25)
            goal = c.post("/api/goal", json={"mode": "auto"}).json()
            stop = threading.Event()
            mover = threading.Thread(target=_move_in_circles, args=(s.api, goal["p_goal"], stop), daemon=True)
            mover.start()
            time.sleep(1.5)
            params = {"controller": a.controller, "trials": a.trials, "seed": 0, "objects": [a.object]}
            if ckpt is not None:
                params["checkpoint"] = "tiny"
            runs = []
            for _ in range(a.repeat):       # the machine is shared: the windows again, in the same order
                idle = _window(c, a.seconds, None)
                one = _eval_window(c, s, {**params, "workers": 1}, a.seconds)
                two = _eval_window(c, s, {**params, "workers": 2}, a.seconds)
                idle_after = _window(c, a.seconds, None)
                runs.append(_run(idle, one, two, idle_after))
            stop.set()
            mover.join(5)
    finally:
        s.stop()
    keys = ("ticks_per_s", "sim_s_per_wall_s", "worst_1s_sim_s_per_wall_s", "late_ticks_per_s", "job_trials_per_s")
    out = {"object": a.object, "controller": a.controller, "window_s": a.seconds, "repeat": a.repeat,
           "machine_before": machine_before, "machine_after": _load(),
           "targets": {"ticks_per_s": TICK_HZ, "sim_s_per_wall_s": 1.0, "scene_pubs_per_s": SCENE_HZ,
                       "camera_pubs_per_s": CAMERA_HZ},
           "summary": {w: {k: [r[w][k] for r in runs] for k in keys}
                       for w in ("idle", "eval_workers_1", "eval_workers_2", "idle_after")},
           "runs": runs,
           "note": "server-side counters of `studio serve` (no browser connected); the arm follows teleop "
                   "targets in every window; the job's processes inherit the job child's nice value; "
                   "other users' work shares the machine (see loadavg)"}
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
