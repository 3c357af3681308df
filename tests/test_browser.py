"""The studio page in real headless Chromium (Playwright, the system /usr/bin/chromium):
the page connects, the wrist images update, Register goal changes the server's goal, a
sweep advances its progress bar, and Insert feeds the Δp plot. One server, one page."""
from __future__ import annotations

import time
from pathlib import Path

import pytest

from tools.studio_server import NO_SHADOWS, StudioServer, draw_3d_view, launch_chromium, tiny_checkpoint, until

pytest.importorskip("playwright.sync_api")
if not Path("/usr/bin/chromium").exists():
    pytest.skip("no /usr/bin/chromium", allow_module_level=True)


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("studio_browser")
    s = StudioServer(tmp, checkpoint=tiny_checkpoint(tmp / "tiny.safetensors"), extra=NO_SHADOWS).wait()
    yield s
    s.stop()


@pytest.fixture(scope="module")
def api(server):
    with server.client() as c:
        yield c


@pytest.fixture(scope="module")
def page(server):
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = launch_chromium(p)
        pg = b.new_page(viewport={"width": 1000, "height": 700})
        pg.goto(server.page)
        assert draw_3d_view(pg, False)      # these tests read panels, images and plots, not the 3-D view
        yield pg
        b.close()


def tab(page, name: str) -> None:
    page.get_by_role("tab", name=name, exact=True).click()
    time.sleep(0.4)


def test_page_connects(page):
    page.get_by_text("EasyInsert Studio").first.wait_for(timeout=40_000)
    page.get_by_role("tab", name="Goal", exact=True).wait_for(timeout=20_000)
    for name in ("Scene", "Teleop", "Goal", "Record", "Sweep", "Fine-tune", "Run", "Dataset"):
        assert page.get_by_role("tab", name=name, exact=True).count() == 1, name
    assert page.evaluate("() => document.querySelectorAll('canvas').length") >= 1


def _cam_srcs(page) -> list[str]:
    return page.evaluate("() => Array.from(document.querySelectorAll('img'))"
                         ".filter(i => i.src.startsWith('blob:')).slice(0, 2).map(i => i.src)")


def test_camera_images_update(page, api):
    first = until(lambda: _cam_srcs(page) if len(_cam_srcs(page)) == 2 else None, 30)
    p = api.get("/api/state").json()["tcp_pose"]
    api.post("/api/teleop/target", json={"x": p[0] + 0.03, "y": p[1], "z": p[2] + 0.03, "yaw": p[3], "speed": 0.1})
    later = until(lambda: (s := _cam_srcs(page)) and s[0] != first[0] and s[1] != first[1] and s, 15)
    assert later != first
    # both <img> show real pixels
    sizes = page.evaluate("() => Array.from(document.querySelectorAll('img')).filter(i => i.src.startsWith('blob:'))"
                          ".slice(0, 2).map(i => [i.naturalWidth, i.naturalHeight])")
    assert all(w >= 96 and h >= 96 for w, h in sizes)
    api.post("/api/teleop/stop")
    api.post("/api/control/release")


def test_register_goal_button(page, api):
    assert api.get("/api/goal").json()["goal"] is None
    tab(page, "Goal")
    page.get_by_role("button", name="Register goal (auto)").click()
    g = until(lambda: api.get("/api/goal").json()["goal"], 30)
    assert g["mode"] == "auto" and g["error_mm"] < 1.0
    page.get_by_text("error vs ground truth").wait_for(timeout=10_000)


def _bar_value(page, button: str) -> float:
    """aria-valuenow of the progress bar next to the named button (same panel)."""
    return float(page.evaluate("""(label) => {
        const b = Array.from(document.querySelectorAll('button')).find(x => x.textContent.trim() === label);
        for (let e = b; e; e = e.parentElement) {
            const bar = e.querySelector('[role=progressbar]');
            if (bar) return bar.getAttribute('aria-valuenow');
        }
        return -1; }""", button))


def test_sweep_progress_bar(page, api):
    tab(page, "Sweep")
    assert _bar_value(page, "Start sweep") == 0.0
    page.get_by_role("button", name="Start sweep").click()
    # The job runs in a nice'd child process (spawn + imports + its own Workcell): on a
    # loaded 2-core machine its first progress can take a minute.
    until(lambda: _bar_value(page, "Start sweep") > 0.0, 180)
    until(lambda: _bar_value(page, "Start sweep") >= 100.0, 240)
    # The bar fills with the last sample; the job turns "succeeded" only after its
    # episode file is closed and indexed, a moment later.
    until(lambda: api.get("/api/jobs").json()[-1]["state"] != "running", 60)
    jobs = api.get("/api/jobs").json()
    assert jobs and jobs[-1]["kind"] == "sweep" and jobs[-1]["state"] == "succeeded"


def _plot_pixels(page) -> str:
    # the first uPlot chart's canvas (Δx): its pixels change when data arrives
    return page.evaluate("() => { const c = document.querySelector('.u-wrap canvas'); return c ? c.toDataURL() : '' }")


def test_insert_feeds_delta_p_plot(page, api):
    until(lambda: api.get("/api/health").json()["policy"]["state"] == "ready", 60)
    tab(page, "Run")
    page.locator(".u-wrap canvas").first.wait_for(timeout=10_000)
    before = _plot_pixels(page)
    page.get_by_role("button", name="Insert", exact=True).click()
    until(lambda: (api.get("/api/run").json().get("n_ticks") or 0) >= 2, 90)
    until(lambda: _plot_pixels(page) != before, 60)
    legend = page.locator(".u-legend").first.inner_text()
    assert "pred" in legend and "true" in legend
    api.post("/api/run/stop")
