"""Issue 16 documentation: a screenshot of the Dataset panel's many-episode view and the
entity tree of a rollout saved with "save to rerun".

    .venv/bin/python tools/dataset_screenshots.py [--out docs/screenshots] [--episodes 160]

Also the selected episode's Δp-over-time charts (dataset_delta_p.png). Writes a dataset of
short sweep episodes whose wrist views are real renders of the
rectangle workcell (poses in the sweep box around the true goal; tags, success labels and
two seeded defects: one too short, one with repeated frames), starts `studio serve` on it,
captures the Dataset tab at 1440 x 900 (headless Chromium), runs one oracle insertion,
saves it to rerun through POST /api/run/rrd and writes the entity tree that rerun's own
reader finds in that file (rerun's web viewer is not run here: it is not available offline).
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
import numpy as np

from tools.studio_server import StudioServer, dismiss_webgl_notice, launch_chromium


def write_dataset(root: Path, n_episodes: int) -> None:
    from data.episode import EpisodeWriter
    from data.index import DatasetIndex
    from data.sample import EpisodeMeta, Sample
    from sim.scene import WorkcellConfig
    from sim.workcell import Workcell
    from studio.store import Store

    spec = Store(root.parents[2] / "library-scratch").resolve_object("rectangle")
    wc = Workcell(spec, WorkcellConfig(), seed=0)
    rng = np.random.default_rng(0)
    root.mkdir(parents=True)
    ids = []
    for e in range(n_episodes):
        wc.randomize(np.random.default_rng(e))
        g = wc.goal_true()
        meta = EpisodeMeta(object_name=spec.name, symmetry=wc.symmetry, kind="sweep", p_goal=g,
                           T_world_socket=wc.socket_pose, hz=15.0,
                           image_size=(wc.cfg.image_size, wc.cfg.image_size))
        n = 3 if e == 7 else 16
        c = rng.uniform([-0.03, -0.03, 0.05, -0.3], [0.03, 0.03, 0.09, 0.3])
        with EpisodeWriter(root / f"sweep_{e:03d}.mcap", meta) as w:
            for i in range(n):
                k = 4 if (e == 11 and i in (5, 6)) else i
                p = g + c + np.array([0.01 * np.sin(0.5 * k), 0.01 * np.cos(0.5 * k), 0.002 * k, 0.05 * np.sin(0.4 * k)])
                wc.teleport(p)
                a, b = wc.render()
                w.add(Sample(t_sim=i / 15.0, T_world_tcp=wc.tcp_pose() if k == i else p, images=(a, b), contact=False))
        ids.append(meta.episode_id)
    with DatasetIndex(root) as ix:
        ix.tag([ids[e] for e in range(0, n_episodes, 3)], "good")
        ix.tag([ids[e] for e in range(0, n_episodes, 10)], "bad")
        ix.set_outcome([ids[e] for e in range(0, n_episodes, 2)], "success")
        ix.set_outcome([ids[e] for e in range(1, n_episodes, 4)], "failure")
    wc.close()


def entity_tree(path: Path) -> str:
    """The entity paths of an .rrd with their row counts and components, as rerun's reader
    (rerun.chunk.RrdReader) summarises them."""
    from rerun.chunk import RrdReader

    return RrdReader(path).store().summary()


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=str(ROOT / "docs" / "screenshots"))
    ap.add_argument("--episodes", type=int, default=160)
    a = ap.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix="studio-ds-shots-"))
    t0 = time.time()
    write_dataset(tmp / "studio-data" / "datasets" / "rectangle-sweeps", a.episodes)
    print(f"dataset written in {time.time() - t0:.0f} s", flush=True)
    s = StudioServer(tmp).wait()
    c = httpx.Client(base_url=s.api, timeout=120, headers={"X-Studio-Client": "screenshots"})
    from playwright.sync_api import sync_playwright

    try:
        end = time.monotonic() + 300
        while c.get("/api/datasets/rectangle-sweeps/browse").json()["quality"]["pending"]:
            assert time.monotonic() < end, "quality check did not finish"
            time.sleep(1)
        with sync_playwright() as p:
            b = launch_chromium(p)
            pg = b.new_page(viewport={"width": 1440, "height": 900})
            pg.set_default_timeout(180_000)
            pg.goto(s.page)
            pg.get_by_role("tab", name="Dataset", exact=True).wait_for(timeout=120_000)
            time.sleep(3)
            dismiss_webgl_notice(pg)
            pg.get_by_role("tab", name="Dataset", exact=True).click()
            pg.wait_for_function("() => document.querySelectorAll('.ds-card img').length >= 24", timeout=180_000)
            time.sleep(2)
            pg.screenshot(path=str(out / "dataset_many.png"))
            print("saved", out / "dataset_many.png", flush=True)
            # the selected episode's Δp over time, below its frame
            pg.get_by_text("Δp over time", exact=False).first.scroll_into_view_if_needed()
            pg.wait_for_function("() => Object.values((window.__viserTestpoints || {}).uplots || {}).some("
                                 "u => u.chart.root.isConnected && u.chart.data[0].length > 2)", timeout=120_000)
            time.sleep(2)
            pg.screenshot(path=str(out / "dataset_delta_p.png"))
            print("saved", out / "dataset_delta_p.png", flush=True)
            b.close()
        r = c.post("/api/run/insert", json={"controller": "oracle", "seed": 2, "speed": 0.0})
        r.raise_for_status()
        while c.get("/api/run").json()["status"] in ("running", "idle"):
            time.sleep(0.3)
        ans = c.post("/api/run/rrd", json={"name": "oracle-rollout"}).json()
        text = (f"# Entity tree of a rollout saved with the Run panel's 'Save last run to rerun' / POST /api/run/rrd\n"
                f"# ({ans['iterations']} controller iterations, status {ans['status']}), as rerun.chunk.RrdReader "
                f"summarises the file\n" + entity_tree(Path(ans["rrd"])) + "\n")
        (out / "rerun_rollout_entities.txt").write_text(text)
        print("saved", out / "rerun_rollout_entities.txt", flush=True)
    finally:
        c.close()
        s.stop()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
