"""What a Playwright action costs in the studio's page with its 3-D view drawn and shrunk
(`tools.studio_server.draw_3d_view`), with and without shadows (the Teleop panel's
*Shadows* box), in the same run: a real `studio serve` (default: shadows on), headless
Chromium (software WebGL), 1100 x 800, the mean time of a tab click (Teleop, then Dataset,
`--clicks` times each way) and the page's requestAnimationFrame rate over 3 s. Order:
drawn, shrunk, drawn again (all with shadows), then drawn and shrunk without shadows.

    MUJOCO_GL=egl .venv/bin/python bench/bench_page_actions.py [--clicks 3] [--out results/bench/page_actions.json]

Prints one JSON line; writes `--out`.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tools.studio_server import StudioServer, draw_3d_view, launch_chromium  # noqa: E402

RAF_JS = """() => new Promise(res => { let n = 0; const t0 = performance.now();
  function f() { n++; if (performance.now() - t0 < 3000) requestAnimationFrame(f); else res(n / 3); }
  requestAnimationFrame(f); })"""
SIZE_JS = "() => { const c = document.querySelector('canvas[data-engine^=\"three\"]'); return [c.width, c.height]; }"


def measure(page, clicks: int) -> dict:
    t0 = time.monotonic()
    for _ in range(clicks):
        page.get_by_role("tab", name="Teleop", exact=True).click()
        page.get_by_role("tab", name="Dataset", exact=True).click()
    per = (time.monotonic() - t0) / (2 * clicks)
    return {"tab_click_s": round(per, 3), "raf_per_s": round(page.evaluate(RAF_JS), 2),
            "canvas_px": page.evaluate(SIZE_JS)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--clicks", type=int, default=3)
    ap.add_argument("--out", default=str(ROOT / "results/bench/page_actions.json"))
    a = ap.parse_args()
    from playwright.sync_api import sync_playwright

    out: dict = {"bench": "page_actions", "viewport": [1100, 800], "clicks_each_way": a.clicks,
                 "loadavg_start": [round(x, 2) for x in os.getloadavg()]}
    srv = StudioServer(Path(tempfile.mkdtemp(prefix="bench-page-actions-"))).wait(180)
    try:
        with sync_playwright() as pw:
            b = launch_chromium(pw)
            page = b.new_page(viewport={"width": 1100, "height": 800})
            page.set_default_timeout(120_000)
            page.goto(srv.page)
            page.get_by_role("tab", name="Dataset", exact=True).wait_for(timeout=180_000)
            time.sleep(3)
            out["drawn"] = measure(page, a.clicks)
            draw_3d_view(page, False)
            time.sleep(2)
            out["shrunk"] = measure(page, a.clicks)
            draw_3d_view(page, True)
            time.sleep(2)
            out["drawn_again"] = measure(page, a.clicks)
            page.get_by_role("tab", name="Teleop", exact=True).click()
            page.get_by_label("Shadows", exact=True).uncheck()
            time.sleep(2)
            out["drawn_no_shadows"] = measure(page, a.clicks)
            draw_3d_view(page, False)
            time.sleep(2)
            out["shrunk_no_shadows"] = measure(page, a.clicks)
            b.close()
    finally:
        srv.stop()
    out["loadavg_end"] = [round(x, 2) for x in os.getloadavg()]
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
