"""The page's cost of the arm's look: set-up time and frame rate with the Panda's own meshes
(`studio.arm_meshes`), full and simplified, against the sim's capsules, in the same run on
the same machine.

    .venv/bin/python bench/bench_page.py [--seconds 8] [--arms capsules,meshes,meshes-simplified]
        [--repeat 2] [--shots DIR] [--out results/studio/bench_page.json]

Arm looks: `capsules` (the sim's shapes, drawn by mjviser), `meshes` (the DAE files' full
meshes, 134 k triangles) and `meshes-simplified` (`arm_meshes.DEFAULT_BUDGET`, from the
on-disk cache, warmed before the timing; the cold decimation is timed on its own as
`simplify_cold_s`). For each: an in-process studio (StudioApp + WebView, no API) on a free
port; times WebView() (the viser server, the panels and, for meshes, loading the GLBs) and
the page in headless Chromium (software WebGL, 1440 x 900) from goto until its tabs show
and until the first frame after the scene arrived; then counts requestAnimationFrame
callbacks (the frames the page can draw) for `seconds` while the arm sweeps back and
forth under teleop (so every frame has new body poses to draw); counts the GLBs' triangles
and bytes. Prints one JSON object (the load average at each look's start).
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

from tools.studio_server import free_port, launch_chromium  # noqa: E402

FPS_JS = """(ms) => new Promise(done => { let n = 0; const t0 = performance.now();
  const f = () => { n++; if (performance.now() - t0 < ms) requestAnimationFrame(f);
                    else done(n * 1000 / (performance.now() - t0)); };
  requestAnimationFrame(f); })"""


ARMS = ("capsules", "meshes", "meshes-simplified")


def measure(arm: str, seconds: float, shots: Path | None) -> dict:
    from playwright.sync_api import sync_playwright

    import studio.arm_meshes as am
    from studio.app import StudioApp, StudioConfig
    from studio.security import OriginPolicy
    from studio.web import WebView

    if arm not in ARMS:
        raise SystemExit(f"unknown arm look {arm!r}: one of {', '.join(ARMS)}")
    tmp = Path(tempfile.mkdtemp(prefix=f"bench-page-{arm}-"))
    out: dict = {"arm": arm}
    budget = am.DEFAULT_BUDGET if arm == "meshes-simplified" else None
    if budget is not None:
        t0 = time.perf_counter()     # the first start's decimation, into an empty cache
        am.load_arm_glbs(budget, tmp / "arm-cache")
        out["simplify_cold_s"] = round(time.perf_counter() - t0, 2)
        out["budget"] = {"triangles_per_body": budget.triangles_per_body,
                         "keep_parts_below": budget.keep_parts_below, "crease_deg": budget.crease_deg}
        am.load_arm_glbs(budget)     # warm the real cache: later starts read it
    am.load_arm_glbs.cache_clear()   # WebView() below loads them (DAE files or cache) itself
    loaded: list = []
    orig = am.load_arm_glbs

    def load_for_this_look():
        loaded.append(orig(budget))
        return loaded[-1]

    app = StudioApp(StudioConfig(object="rectangle", data_dir=str(tmp / "data"))).start()
    port = free_port()
    am.load_arm_glbs = load_for_this_look   # what WebView._build_arm imports at call time
    try:
        t0 = time.perf_counter()
        view = WebView(app, host="127.0.0.1", port=port, arm_meshes=(arm != "capsules"),
                       policy=OriginPolicy.for_bind("127.0.0.1", [port], token_mode=False))
        webview_s = time.perf_counter() - t0
    finally:
        am.load_arm_glbs = orig
    app.call("take_control", "bench")
    home = app.snapshot()["tcp_pose"]
    glbs = loaded[-1] if loaded else None
    out.update({"arm_meshes_drawn": bool(view._arm), "webview_setup_s": round(webview_s, 2),
                # capsules: drawn by mjviser from the sim's geoms, not GLBs
                "arm_triangles": sum(am.glb_triangles(b) for b in glbs.values()) if glbs else None,
                "arm_glb_bytes": sum(map(len, glbs.values())) if glbs else None})
    try:
        with sync_playwright() as p:
            b = launch_chromium(p)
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
    ap.add_argument("--arms", default=",".join(ARMS))
    ap.add_argument("--repeat", type=int, default=1,
                    help="rounds over the arm looks, every second one in reverse order (so a load "
                         "that drifts during the run does not favour one look)")
    ap.add_argument("--shots", default=None, help="a folder for one screenshot per arm look")
    ap.add_argument("--out", default=None, help="also write the JSON here (atomically)")
    a = ap.parse_args()
    import os

    from sim.files import atomic_write_text

    arms = a.arms.split(",")
    runs = []
    for r in range(max(a.repeat, 1)):
        for arm in (arms if r % 2 == 0 else arms[::-1]):
            load = round(os.getloadavg()[0], 2)
            runs.append({"round": r, "load_avg_1m": load,
                         **measure(arm, a.seconds, Path(a.shots) if a.shots else None)})
    loads = [x["load_avg_1m"] for x in runs]
    res = {"machine": {"cpus": os.cpu_count(), "load_avg_1m": round(sum(loads) / len(loads), 2),
                       "load_avg_1m_range": [min(loads), max(loads)],
                       "load_avg_1_5_15m_at_end": [round(x, 2) for x in os.getloadavg()]},
           "renderer": "headless Chromium, SwiftShader (software WebGL), 1440 x 900",
           "command": "bench/bench_page.py " + " ".join(sys.argv[1:]),
           "seconds_per_window": a.seconds, "runs": runs}
    text = json.dumps(res, indent=1)
    print(text)
    if a.out:
        atomic_write_text(a.out, text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
