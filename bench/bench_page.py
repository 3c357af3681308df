"""The page's cost of the arm's look: set-up time and frame rate with the Panda's own meshes
(`studio.arm_meshes`) against the sim's capsules, in the same run on the same machine.

    .venv/bin/python bench/bench_page.py [--seconds 8] [--arms capsules,meshes] [--shots DIR]

For each arm look: an in-process studio (StudioApp + WebView, no API) on a free port;
times WebView() (the viser server, the panels and, for meshes, loading the DAE files) and
the page in headless Chromium (software WebGL, 1440 x 900) from goto until its tabs show
and until the first frame after the scene arrived; then counts requestAnimationFrame
callbacks (the frames the page can draw) for `seconds` while the arm sweeps back and
forth under teleop (so every frame has new body poses to draw). Prints one JSON object.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tools.studio_server import CHROMIUM_ARGS, free_port  # noqa: E402

FPS_JS = """(ms) => new Promise(done => { let n = 0; const t0 = performance.now();
  const f = () => { n++; if (performance.now() - t0 < ms) requestAnimationFrame(f);
                    else done(n * 1000 / (performance.now() - t0)); };
  requestAnimationFrame(f); })"""


def measure(arm: str, seconds: float, shots: Path | None) -> dict:
    from playwright.sync_api import sync_playwright

    from studio.app import StudioApp, StudioConfig
    from studio.security import OriginPolicy
    from studio.web import WebView

    tmp = Path(tempfile.mkdtemp(prefix=f"bench-page-{arm}-"))
    app = StudioApp(StudioConfig(object="rectangle", data_dir=str(tmp / "data"))).start()
    port = free_port()
    t0 = time.perf_counter()
    view = WebView(app, host="127.0.0.1", port=port, arm_meshes=(arm == "meshes"),
                   policy=OriginPolicy.for_bind("127.0.0.1", [port], token_mode=False))
    webview_s = time.perf_counter() - t0
    app.call("take_control", "bench")
    home = app.snapshot()["tcp_pose"]
    out = {"arm": arm, "arm_meshes_drawn": bool(view._arm), "webview_setup_s": round(webview_s, 2)}
    try:
        with sync_playwright() as p:
            b = p.chromium.launch(executable_path="/usr/bin/chromium", args=CHROMIUM_ARGS)
            pg = b.new_page(viewport={"width": 1440, "height": 900})
            pg.set_default_timeout(180_000)
            t0 = time.perf_counter()
            pg.goto(f"http://127.0.0.1:{port}/")
            pg.get_by_role("tab", name="Goal", exact=True).wait_for()
            out["page_tabs_s"] = round(time.perf_counter() - t0, 2)
            pg.evaluate(FPS_JS, 200)     # one short window: the scene's meshes are in by then
            out["page_first_frames_s"] = round(time.perf_counter() - t0, 2)
            time.sleep(2.0)
            stop = [False]

            def sweep():          # the arm keeps moving: ±6 cm in y at 4 s per period
                k = 0
                while not stop[0]:
                    y = home[1] + 0.06 * math.sin(k * 0.2 * math.pi / 2)
                    try:
                        app.call("teleop_target", "bench", pose=[home[0], y, home[2], home[3]])
                    except Exception:
                        pass
                    k += 1
                    time.sleep(0.2)

            import threading
            th = threading.Thread(target=sweep, daemon=True)
            th.start()
            time.sleep(1.0)
            out["page_fps_moving"] = round(pg.evaluate(FPS_JS, int(seconds * 1000)), 2)
            stop[0] = True
            th.join(2)
            time.sleep(1.0)
            out["page_fps_still"] = round(pg.evaluate(FPS_JS, int(seconds * 1000)), 2)
            if shots is not None:
                shots.mkdir(parents=True, exist_ok=True)
                pg.screenshot(path=str(shots / f"arm_{arm}.png"))
            b.close()
    finally:
        view.stop()
        app.stop()
    return out


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--arms", default="capsules,meshes")
    ap.add_argument("--shots", default=None, help="a folder for one screenshot per arm look")
    a = ap.parse_args()
    import os

    res = {"machine": {"cpus": os.cpu_count(), "load_avg_1m": round(os.getloadavg()[0], 2)},
           "renderer": "headless Chromium, SwiftShader (software WebGL), 1440 x 900",
           "runs": [measure(arm, a.seconds, Path(a.shots) if a.shots else None) for arm in a.arms.split(",")]}
    print(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
