"""Screenshots of every studio panel into docs/screenshots/ (real headless Chromium).

    .venv/bin/python tools/studio_screenshots.py [--checkpoint CKPT] [--out docs/screenshots] [--only run,...]

Starts `studio serve` on free ports with a scratch data dir, drives a short session
through the API and the page (goal, sweep, a recorded teleop episode, a fine-tune with
tiny settings, an insertion) and captures each tab after its action.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import httpx

from tools.studio_server import (
    StudioServer,
    dismiss_webgl_notice,
    launch_chromium,
    tiny_checkpoint,
    wait_job,
)

PANELS = ("scene", "teleop", "goal", "record", "sweep", "finetune", "run", "dataset")


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--checkpoint", default=None, help="default: a tiny untrained one (plots still move)")
    ap.add_argument("--out", default=str(ROOT / "docs" / "screenshots"))
    ap.add_argument("--only", default=",".join(PANELS), help=f"comma-separated panels of {', '.join(PANELS)}")
    a = ap.parse_args()
    only = {x.strip() for x in a.only.split(",") if x.strip()}
    if not only or not only <= set(PANELS):
        ap.error(f"--only takes panels of {', '.join(PANELS)}, got {a.only!r}")
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix="studio-shots-"))
    ckpt = Path(a.checkpoint) if a.checkpoint else tiny_checkpoint(tmp / "tiny.safetensors")
    s = StudioServer(tmp, checkpoint=ckpt).wait()
    c = httpx.Client(base_url=s.api, timeout=120, headers={"X-Studio-Client": "screenshots"})
    from playwright.sync_api import sync_playwright

    try:
        with sync_playwright() as p:
            b = launch_chromium(p)
            pg = b.new_page(viewport={"width": 1440, "height": 900})
            pg.set_default_timeout(180_000)      # software WebGL on a loaded machine is slow
            pg.goto(s.page)
            pg.get_by_role("tab", name="Goal", exact=True).wait_for(timeout=60_000)
            time.sleep(3)
            dismiss_webgl_notice(pg)

            def shot(tab: str, name: str, wait: float = 1.5):
                pg.get_by_role("tab", name=tab, exact=True).click()
                time.sleep(wait)
                pg.screenshot(path=str(out / f"{name}.png"))
                print("saved", out / f"{name}.png", flush=True)

            if "scene" in only:
                shot("Scene", "scene")
            if "teleop" in only:
                p0 = c.get("/api/state").json()["tcp_pose"]
                c.post("/api/teleop/target", json={"x": p0[0] + 0.02, "y": p0[1] - 0.02, "z": p0[2] - 0.03,
                                                    "yaw": p0[3] + 0.3, "speed": 0.1})
                time.sleep(2)
                # one keyboard jog, so the key box shows itself in use (focused, its last jog)
                pg.get_by_role("tab", name="Teleop", exact=True).click()
                box = pg.frame_locator('iframe[title="Keyboard and gamepad jog"]').locator("#box")
                box.click()
                box.press("w")
                time.sleep(2)
                shot("Teleop", "teleop")
            if only & {"goal", "record", "dataset"}:
                pg.get_by_role("tab", name="Goal", exact=True).click()
                pg.get_by_role("button", name="Register goal (auto)").click()
                while c.get("/api/goal").json()["goal"] is None:
                    time.sleep(0.3)
                c.post("/api/control/release")
                if "goal" in only:
                    shot("Goal", "goal", 2.5)
            if only & {"record", "dataset"}:
                g = c.get("/api/goal").json()["goal"]["p_goal"]
                c.post("/api/teleop/target", json={"x": g[0], "y": g[1], "z": g[2] + 0.015, "yaw": g[3]})
                time.sleep(1.0)
                c.post("/api/recording/start", json={"dataset": "rectangle"})
                for k in range(6):
                    c.post("/api/teleop/target", json={"x": g[0] + 0.003 * (-1) ** k, "y": g[1] + 0.002 * k / 6,
                                                        "z": g[2] + 0.004, "yaw": g[3]})
                    time.sleep(0.5)
                if "record" in only:
                    shot("Record", "record", 0.5)
                c.post("/api/recording/stop")
            if "sweep" in only:
                pg.get_by_role("tab", name="Sweep", exact=True).click()
                pg.get_by_label("Samples").fill("3000")
                pg.get_by_role("button", name="Start sweep").click()
                for _ in range(200):
                    jobs = c.get("/api/jobs").json()
                    if jobs and jobs[-1]["kind"] == "sweep" and jobs[-1]["progress"]["fraction"] > 0.2:
                        break
                    time.sleep(0.2)
                time.sleep(1.0)
                pg.screenshot(path=str(out / "sweep.png"))
                print("saved sweep", flush=True)
                c.post(f"/api/jobs/{jobs[-1]['id']}/cancel")
                wait_job(c, jobs[-1]["id"], 120)
            if "finetune" in only:
                pg.get_by_role("tab", name="Fine-tune", exact=True).click()
                time.sleep(1)
                r = c.post("/api/jobs", json={"kind": "finetune", "params": {
                    "init": ckpt.stem, "out": "shots-ft", "sim_minutes": 0.1, "steps": 4, "batch": 4,
                    "eval_trials": 2, "load_after": False}}).json()
                # the panel follows the newest fine-tune job, also one started through the API
                wait_job(c, r["id"], 600)
                shot("Fine-tune", "finetune", 1.5)
            if "run" in only:
                pg.get_by_role("tab", name="Run", exact=True).click()
                c.post("/api/control/release")
                c.post("/api/run/insert", json={"controller": "c2f", "seed": 3, "speed": 0.5})
                for _ in range(400):
                    run = c.get("/api/run").json()
                    if run["status"] != "running" or (run.get("n_ticks") or 0) >= 6:
                        break
                    time.sleep(0.2)
                shot("Run", "run", 0.3)
                c.post("/api/run/stop")
            if "dataset" in only:
                pg.get_by_role("tab", name="Dataset", exact=True).click()
                pg.get_by_role("button", name="Refresh list").click()
                time.sleep(2)
                shot("Dataset", "dataset", 1.0)
            b.close()
    finally:
        c.close()
        s.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
