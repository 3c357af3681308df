"""Where does a websocket reconnect's memory go? StudioApp + WebView in this process, N
reconnects per round (connect, first message, close), and after each round: RSS, the
count of live Python objects per type (gc), and RSS after ``malloc_trim(0)`` (what glibc
holds free but has not given back).

    MUJOCO_GL=egl .venv/bin/python tools/ws_reconnect_probe.py [--rounds 4] [--per-round 100]
        [--glibc-defaults]

Prints one JSON line. What it shows and what it hides (docs/RELIABILITY.md): the RSS step
of the first reconnects is free heap that glibc keeps (its dynamic mmap threshold, fixed by
`studio.malloc`). Its object counts stay flat because it calls ``gc.collect()`` before
counting, and that collection is what frees the per-client reference cycle of viser's
connection handler (broken since in `studio.web._clearing_frame`): for the leak itself use
`studio.malloc.memory_report` (``STUDIO_MEMORY_DUMP``, SIGUSR1) on a real `studio serve`.
"""
from __future__ import annotations

import argparse
import asyncio
import collections
import ctypes
import gc
import json
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def rss_mb() -> float:
    st = Path("/proc/self/status").read_text()
    return round(int(next(ln for ln in st.splitlines() if ln.startswith("VmRSS")).split()[1]) / 1024, 1)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--per-round", type=int, default=100)
    ap.add_argument("--glibc-defaults", action="store_true", help="keep glibc's dynamic thresholds (the before)")
    a = ap.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    from studio.malloc import KEEP_DEFAULTS_ENV

    if a.glibc_defaults:
        os.environ[KEEP_DEFAULTS_ENV] = "1"
    import viser
    import websockets

    from studio.app import StudioApp, StudioConfig
    from studio.web import WebView
    from tools.studio_server import free_port

    libc = ctypes.CDLL(None)
    app = StudioApp(StudioConfig(data_dir=tempfile.mkdtemp(prefix="wsprobe-"), render=True)).start()
    port = free_port()
    WebView(app, port=port)

    async def connect(n: int) -> None:
        for _ in range(n):
            async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"],
                                          max_size=2**27) as w:
                await asyncio.wait_for(w.recv(), 20)

    def objects() -> collections.Counter:
        gc.collect()
        return collections.Counter(type(o).__name__ for o in gc.get_objects())

    time.sleep(3.0)
    asyncio.run(connect(20))
    time.sleep(2.0)
    o0, rounds = objects(), []
    start = rss_mb()
    for _ in range(a.rounds):
        asyncio.run(connect(a.per_round))
        time.sleep(2.0)
        before_trim = rss_mb()
        o1 = objects()
        grew = sorted(((o1[k] - o0.get(k, 0), k) for k in o1 if o1[k] > o0.get(k, 0)), reverse=True)[:5]
        libc.malloc_trim(0)
        rounds.append({"rss_mb": before_trim, "rss_mb_after_malloc_trim": rss_mb(),
                       "python_objects_grown": [[k, n] for n, k in grew]})
    app.stop()
    print(json.dumps({"glibc_defaults": a.glibc_defaults, "per_round": a.per_round, "rss_mb_start": start,
                      "rounds": rounds, "load_avg_1min": round(os.getloadavg()[0], 1)}))
    sys.stdout.flush()
    os._exit(0)     # skip viser's / EGL's teardown


if __name__ == "__main__":
    raise SystemExit(main())
