"""Soak: several clients on one studio for a long time; the server must not grow or fall behind.

    .venv/bin/python bench/bench_soak.py [--minutes 30] [--pollers 3] [--websockets 1] [--browser]
                                         [--out results/studio/bench_soak.json]
    .venv/bin/python bench/bench_soak.py --reconnects 200 [--rounds 4] [--out results/bench/reconnect.json]

Starts `studio serve` (page + API) on free ports and runs, for --minutes:
- `--pollers` API clients, each looping GET /api/health, /api/state, /api/telemetry and a
  teleop target (every 8th request), recording latencies and non-2xx answers;
- `--websockets` clients speaking viser's protocol that stay connected and count bytes;
- with --browser, the page in headless Chromium (/usr/bin/chromium through Playwright);
- one reconnecting websocket client (connect, first message, close; once per 2 s).

Measured: server RSS after a warm-up minute (or a tenth of the run when shorter) and at the
end (growth %), threads and file descriptors, the sim's real-time factor over the run
(t_sim_total advance / wall time; 1.0 = real time), API errors and p50 / p99 latency. The
30-minute soak is the reliability goal; `tests/test_soak.py` runs the same `soak()` for 10
minutes in CI (with the page) and checks it. Prints one JSON object and writes it to --out.

`--reconnects N`: instead of the soak, websocket reconnects alone (connect, first message,
close), 20 to warm up, then --rounds rounds of N, with the server's RSS, threads and file
descriptors after each round, and at the end the server's memory report (SIGUSR1 with
``STUDIO_MEMORY_DUMP``, `studio.malloc.memory_report`: objects only reference cycles hold,
RSS after a full collection and after ``malloc_trim(0)``). Four servers, so the JSON holds
the befores and the after: glibc's default (dynamic) malloc thresholds
(``STUDIO_GLIBC_MALLOC_DEFAULTS=1``) or the studio's fixed ones (`studio.malloc`), each with
viser's per-client reference cycle kept (``STUDIO_WS_KEEP_CYCLES=1``, the state before
`studio.web._clearing_frame`) and broken (the studio's default).
"""
from __future__ import annotations

import argparse
import asyncio
import json
import os
import shutil
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import httpx  # noqa: E402
import numpy as np  # noqa: E402

from tools.studio_server import StudioServer, launch_chromium  # noqa: E402


def proc_counts(pid: int) -> dict:
    st = Path(f"/proc/{pid}/status").read_text()
    rss = int(next(ln for ln in st.splitlines() if ln.startswith("VmRSS")).split()[1])
    return {"rss_mb": round(rss / 1024, 1), "threads": len(os.listdir(f"/proc/{pid}/task")),
            "fds": len(os.listdir(f"/proc/{pid}/fd"))}


def poller(api: str, stop: threading.Event, lat: list, errors: list, seed: int) -> None:
    rng = np.random.default_rng(seed)
    paths = ["/api/health", "/api/state", "/api/telemetry"]
    with httpx.Client(base_url=api, timeout=30, headers={"X-Studio-Client": f"soak-{seed}"}) as c:
        k = 0
        while not stop.is_set():
            t0 = time.perf_counter()
            try:
                if k % 8 == 7:
                    r = c.post("/api/teleop/target", json={"x": float(rng.uniform(0.45, 0.65)),
                                                           "y": float(rng.uniform(-0.1, 0.1)),
                                                           "z": float(rng.uniform(0.1, 0.25)), "yaw": 0.0})
                    if r.status_code == 409:        # another poller holds control: expected
                        c.post("/api/control/take")
                        r = None
                else:
                    r = c.get(paths[k % 3])
                if r is not None and r.status_code >= 300:
                    errors.append(f"{r.request.url.path}: {r.status_code}")
            except httpx.HTTPError as e:
                errors.append(f"{type(e).__name__}: {e}")
            lat.append(time.perf_counter() - t0)
            k += 1
            time.sleep(0.05)


async def ws_client(url: str, version: str, stop: threading.Event, counts: dict, reconnect: bool) -> None:
    import websockets

    while not stop.is_set():
        try:
            async with websockets.connect(url, subprotocols=[f"viser-v{version}"], max_size=2**27) as w:
                counts["connects"] = counts.get("connects", 0) + 1
                while not stop.is_set():
                    msg = await asyncio.wait_for(w.recv(), 10)
                    counts["bytes"] = counts.get("bytes", 0) + len(msg)
                    if reconnect:
                        break
        except Exception as e:  # noqa: BLE001 - counted, the soak goes on
            counts.setdefault("errors", []).append(f"{type(e).__name__}: {e}"[:200])
            await asyncio.sleep(1.0)
        if reconnect:
            await asyncio.sleep(2.0)


def reconnect_rounds(per_round: int, rounds: int, env: dict) -> dict:
    """One `studio serve` (page + API): 20 warm-up reconnects, then `rounds` x `per_round`;
    at the end the server's memory report: what a full garbage collection finds only
    reference cycles holding, and the RSS after it and after ``malloc_trim(0)``."""
    import viser
    import websockets

    tmp = Path(tempfile.mkdtemp(prefix="reconnect-"))
    dump = tmp / "memory.jsonl"
    s = StudioServer(tmp, env={**env, "STUDIO_MEMORY_DUMP": str(dump)}).wait()
    url = f"ws://127.0.0.1:{s.port}"

    async def connect(n: int) -> None:
        for _ in range(n):
            async with websockets.connect(url, subprotocols=[f"viser-v{viser.__version__}"], max_size=2**27) as w:
                await asyncio.wait_for(w.recv(), 20)

    try:
        asyncio.run(connect(20))
        time.sleep(2.0)
        start = proc_counts(s.proc.pid)
        after = []
        t0 = time.monotonic()
        for _ in range(rounds):
            asyncio.run(connect(per_round))
            time.sleep(2.0)                # viser's disconnect callbacks
            after.append(proc_counts(s.proc.pid))
        wall = time.monotonic() - t0
        rep = s.memory_report(dump)
    finally:
        s.stop()
    rss = [start["rss_mb"]] + [p["rss_mb"] for p in after]
    return {"env": env, "start": start, "after_each_round": after,
            "rss_mb_growth_per_round": [round(b - a, 1) for a, b in zip(rss, rss[1:])],
            "rss_mb_growth_total": round(rss[-1] - rss[0], 1),
            "kb_per_reconnect": round(1024 * (rss[-1] - rss[0]) / (per_round * rounds), 1),
            "wall_s": round(wall, 1),
            "at_end": {"gc_unreachable_objects": rep["gc_unreachable"],
                       "garbage_frames": dict(list(rep["garbage_frames"].items())[:5]),
                       "rss_mb": round(rep["rss_kb"] / 1024, 1),
                       "rss_mb_after_gc": round(rep["rss_kb_after_gc"] / 1024, 1),
                       "rss_mb_after_malloc_trim": round(rep.get("rss_kb_after_malloc_trim", 0) / 1024, 1)}}


def browser(page_url: str, stop: threading.Event, out: dict) -> None:
    try:
        from playwright.sync_api import sync_playwright

        with sync_playwright() as p:
            b = launch_chromium(p)
            pg = b.new_page()
            pg.goto(page_url)
            out["browser"] = "open"
            while not stop.wait(5.0):
                pg.evaluate("1")          # the page is alive
            b.close()
    except Exception as e:  # noqa: BLE001
        out["browser"] = f"failed: {type(e).__name__}: {e}"[:300]


def soak(minutes: float, pollers: int = 3, websockets: int = 1, with_browser: bool = False,
         env: dict | None = None) -> dict:
    """One soak of `studio serve` (see the module docstring); the measured figures."""
    import viser

    total_s = minutes * 60.0
    warm_s = min(60.0, total_s / 10)
    tmp = Path(tempfile.mkdtemp(prefix="soak-"))
    s = StudioServer(tmp, env=env).wait()
    stop = threading.Event()
    lat, errors, ws_counts, extra = [], [], [{} for _ in range(websockets + 1)], {}
    threads = [threading.Thread(target=poller, args=(s.api, stop, lat, errors, i), daemon=True)
               for i in range(pollers)]
    url = f"ws://127.0.0.1:{s.port}"
    for i in range(websockets + 1):
        threads.append(threading.Thread(
            target=lambda i=i: asyncio.run(ws_client(url, viser.__version__, stop, ws_counts[i], i == websockets)),
            daemon=True))
    if with_browser:
        threads.append(threading.Thread(target=browser, args=(s.page, stop, extra), daemon=True))
    try:
        for t in threads:
            t.start()
        with httpx.Client(base_url=s.api, timeout=30) as c:
            time.sleep(warm_s)
            h0, p0, w0 = c.get("/api/health").json(), proc_counts(s.proc.pid), time.monotonic()
            n_lat0 = len(lat)
            samples = []
            while time.monotonic() - w0 < total_s - warm_s:
                time.sleep(min(30.0, max(1.0, (total_s - warm_s) / 20)))
                samples.append({"t_s": round(time.monotonic() - w0, 1), **proc_counts(s.proc.pid)})
            h1, p1, w1 = c.get("/api/health").json(), proc_counts(s.proc.pid), time.monotonic()
    finally:
        stop.set()
        for t in threads:
            t.join(15)
        s.stop()
        shutil.rmtree(tmp, ignore_errors=True)
    run_lat = np.array(lat[n_lat0:]) * 1000.0
    res = {
        "minutes": minutes, "measured_s": round(w1 - w0, 1), "warmup_s": warm_s, "pollers": pollers,
        "websockets": websockets, "browser": extra.get("browser", "off"),
        "rss_mb_start": p0["rss_mb"], "rss_mb_end": p1["rss_mb"],
        "rss_growth_pct": round(100.0 * (p1["rss_mb"] - p0["rss_mb"]) / p0["rss_mb"], 2),
        "threads": [p0["threads"], p1["threads"]], "fds": [p0["fds"], p1["fds"]],
        "sim_real_time_factor": round((h1["t_sim_total"] - h0["t_sim_total"]) / (w1 - w0), 3),
        "sim_ok_at_end": h1["ok"], "api_requests": int(run_lat.size), "api_errors": len(errors),
        "api_error_examples": errors[:5],
        "api_p50_ms": round(float(np.percentile(run_lat, 50)), 1) if run_lat.size else None,
        "api_p99_ms": round(float(np.percentile(run_lat, 99)), 1) if run_lat.size else None,
        "ws_connects": [w.get("connects", 0) for w in ws_counts], "ws_errors": sum(len(w.get("errors", []))
                                                                                 for w in ws_counts),
        "ws_mb": [round(w.get("bytes", 0) / 1e6, 1) for w in ws_counts], "samples": samples,
        "load_avg_1min": round(os.getloadavg()[0], 1),
    }
    return res


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--pollers", type=int, default=3)
    ap.add_argument("--websockets", type=int, default=1)
    ap.add_argument("--browser", action="store_true", help="also the page in headless Chromium")
    ap.add_argument("--out", default=None, help="default: results/studio/bench_soak.json, "
                                                "with --reconnects results/bench/reconnect.json")
    ap.add_argument("--reconnects", type=int, default=0, help="reconnects per round (no soak)")
    ap.add_argument("--rounds", type=int, default=4)
    a = ap.parse_args()
    if a.reconnects:
        from studio.malloc import KEEP_DEFAULTS_ENV
        from studio.web import KEEP_CYCLES_ENV

        res = {"reconnects_per_round": a.reconnects, "rounds": a.rounds}
        for name, env in (("glibc_defaults_cycles_kept", {KEEP_DEFAULTS_ENV: "1", KEEP_CYCLES_ENV: "1"}),
                          ("fixed_thresholds_cycles_kept", {KEEP_CYCLES_ENV: "1"}),
                          ("glibc_defaults", {KEEP_DEFAULTS_ENV: "1"}),
                          ("studio_default", {})):
            res[name] = reconnect_rounds(a.reconnects, a.rounds, env)
        res["load_avg_1min"] = round(os.getloadavg()[0], 1)
        return _write(res, a.out or str(ROOT / "results" / "bench" / "reconnect.json"))

    res = soak(a.minutes, a.pollers, a.websockets, a.browser)
    return _write(res, a.out or str(ROOT / "results" / "studio" / "bench_soak.json"))


def _write(res: dict, path: str) -> int:
    print(json.dumps(res))
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
