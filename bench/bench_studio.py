"""Studio smoothness: what a connected browser receives, idle vs while a sweep job runs.

    .venv/bin/python bench/bench_studio.py [--seconds 10] [--object rectangle]

Starts `studio serve` (page + API) on free ports, connects a websocket client speaking
viser's wire protocol (the same stream a browser gets) and counts, per second of wall
time: scene updates (windows that move the workcell's bodies) and wrist-camera images
(image payloads / 2 views), plus the 95th percentile gap between scene updates. It
measures the idle studio, then again while a large sweep job runs on its own Workcell,
in the same run, with the arm kept moving by teleop targets in both windows (viser only
sends what changed). Prints one JSON object.
"""
from __future__ import annotations

import argparse
import asyncio
import json
import math
import sys
import threading
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import httpx  # noqa: E402
import msgspec  # noqa: E402
import numpy as np  # noqa: E402
import zstandard  # noqa: E402

from tools.studio_server import StudioServer  # noqa: E402


def _decode(frame: bytes) -> list[dict]:
    n_inner = int.from_bytes(frame[0:8], "little")
    n_comp = int.from_bytes(frame[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(frame[16:16 + n_comp], max_output_size=n_inner)
    return msgspec.msgpack.decode(inner)["messages"]


def _is_scene(m: dict) -> bool:
    name = str(m.get("name", ""))
    return name.startswith("/bodies/") and "batched" in json.dumps(m, default=str)[:400].lower()


def _is_image(m: dict) -> bool:
    upd = m.get("updates")
    return isinstance(upd, dict) and "_data" in upd


async def _measure(url: str, version: str, seconds: float) -> dict:
    import websockets

    scene_t, images, nbytes, types = [], 0, 0, {}
    async with websockets.connect(url, subprotocols=[f"viser-v{version}"], max_size=2**27) as ws:
        t_end = None
        while True:
            timeout = 5.0 if t_end is None else max(0.01, t_end - time.perf_counter())
            try:
                frame = await asyncio.wait_for(ws.recv(), timeout)
            except asyncio.TimeoutError:
                if t_end is not None:
                    break
                continue
            now = time.perf_counter()
            msgs = _decode(frame)
            if t_end is None:              # skip the initial replay; start counting after it
                if any(m.get("type") == "ReplayDoneMessage" for m in msgs):
                    t0, t_end = now + 1.0, now + 1.0 + seconds
                continue
            if now < t0:
                continue
            if now >= t_end:
                break
            nbytes += len(frame)
            for m in msgs:
                types[m.get("type")] = types.get(m.get("type"), 0) + 1
            if any(_is_scene(m) for m in msgs):
                scene_t.append(now)
            images += sum(_is_image(m) for m in msgs)
    gaps = np.diff(scene_t) if len(scene_t) > 2 else np.array([np.nan])
    return {"scene_hz": round(len(scene_t) / seconds, 2), "camera_hz": round(images / 2 / seconds, 2),
            "scene_gap_p95_ms": round(float(np.nanpercentile(gaps, 95)) * 1000, 1),
            "scene_gap_max_ms": round(float(np.nanmax(gaps)) * 1000, 1),
            "kbytes_per_s": round(nbytes / 1024 / seconds, 1),
            "message_types": dict(sorted(types.items(), key=lambda kv: -kv[1])[:6])}


def _move_in_circles(api: str, g: list, stop: threading.Event) -> None:
    """Teleop targets at 10 Hz on a 3 cm circle, 6 cm above the goal (period 4 s)."""
    with httpx.Client(base_url=api, timeout=10, headers={"X-Studio-Client": "bench"}) as c:
        t0 = time.perf_counter()
        while not stop.is_set():
            a = 2 * math.pi * (time.perf_counter() - t0) / 4.0
            c.post("/api/teleop/target", json={"x": g[0] + 0.03 * math.cos(a), "y": g[1] + 0.03 * math.sin(a),
                                               "z": g[2] + 0.06, "yaw": g[3] + 0.3 * math.sin(a), "speed": 0.1})
            stop.wait(0.1)


def _pub_rates(a: dict, b: dict) -> dict:
    """What the sim thread published (per wall second) between two /api/state stats."""
    dt = max(1e-9, b["wall"] - a["wall"]) if "wall" in a else None
    out = {}
    for k in ("ticks", "scene_pubs", "camera_pubs", "late_ticks"):  # counters since start
        out[k + "_per_s"] = round((b[k] - a[k]) / dt, 1) if dt else None
    return out


def _load() -> dict:
    import os

    la = os.getloadavg()
    return {"loadavg_1m": round(la[0], 2), "cpus": os.cpu_count()}


def main() -> int:
    import viser

    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--object", default="rectangle")
    a = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench-studio-"))
    s = StudioServer(tmp, extra=["--object", a.object]).wait()
    ws_url = f"ws://127.0.0.1:{s.port}"
    try:
        with httpx.Client(base_url=s.api, timeout=60, headers={"X-Studio-Client": "bench"}) as c:
            goal = c.post("/api/goal", json={"mode": "auto"}).json()
            # Keep the arm moving in both windows, as an operator would: viser sends only
            # what changed, so a still scene would look like a slow stream.
            stop = threading.Event()
            mover = threading.Thread(target=_move_in_circles, args=(s.api, goal["p_goal"], stop), daemon=True)
            mover.start()
            time.sleep(1.5)
            st0 = c.get("/api/state").json()["stats"]
            idle = asyncio.run(_measure(ws_url, viser.__version__, a.seconds))
            idle["server_published"] = _pub_rates(st0, c.get("/api/state").json()["stats"])
            job = c.post("/api/jobs", json={"kind": "sweep", "params": {"samples": 100000}}).json()["id"]
            while c.get(f"/api/jobs/{job}").json()["progress"]["done"] == 0:
                time.sleep(0.1)
            d0 = c.get(f"/api/jobs/{job}").json()["progress"]["done"]
            t0 = time.perf_counter()
            st0 = c.get("/api/state").json()["stats"]
            busy = asyncio.run(_measure(ws_url, viser.__version__, a.seconds))
            busy["server_published"] = _pub_rates(st0, c.get("/api/state").json()["stats"])
            d1 = c.get(f"/api/jobs/{job}").json()["progress"]["done"]
            rate = (d1 - d0) / (time.perf_counter() - t0)
            c.post(f"/api/jobs/{job}/cancel")
            stop.set()
            mover.join(5)
    finally:
        s.stop()
    out = {"object": a.object, "window_s": a.seconds, "machine": _load(), "goal_error_mm": goal.get("error_mm"),
           "idle": idle, "during_sweep": busy, "sweep_samples_per_s": round(rate, 1),
           "scene_rate_ratio": round(busy["scene_hz"] / idle["scene_hz"], 3) if idle["scene_hz"] else None,
           "camera_rate_ratio": round(busy["camera_hz"] / idle["camera_hz"], 3) if idle["camera_hz"] else None,
           "server_targets_hz": {"scene": 30.0, "camera": 15.0},
           "note": "one websocket client on the same machine; *_hz = what it received per wall second, "
                   "server_published = what the sim thread sent to viser"}
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
