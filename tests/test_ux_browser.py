"""The studio as an operator lives in it (issue 18), in real headless Chromium against an
in-process studio (StudioApp + WebView + the REST API on free ports), so the test can read
the page's server-side handles (the gizmo) next to what the browser shows:

- a scene change during an API-started run is refused in the page, Stop in the page (a
  client that is not driving) ends the run, Insert comes back, the sample ghosts go;
- the gizmo sits on the TCP after a typed move, and a small drag moves the arm a little;
- a recording after an object switch lands in that object's dataset;
- a relabel across socket placements is refused, done with override, undone in the page;
- an unseated 'current' goal is refused, and registered anyway only when ticked (marked).
"""
from __future__ import annotations

import math
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import pytest

from tools.studio_server import CHROMIUM_ARGS, free_port

pytest.importorskip("playwright.sync_api")
if not Path("/usr/bin/chromium").exists():
    pytest.skip("no /usr/bin/chromium", allow_module_level=True)

HDR = {"X-Studio-Client": "test"}


class InProcessStudio:
    def __init__(self, tmp: Path):
        import uvicorn

        from studio.api import create_api
        from studio.app import StudioApp, StudioConfig
        from studio.security import OriginPolicy
        from studio.web import WebView

        self.port, self.api_port = free_port(), free_port()
        # the insertions use the oracle controller (fast; no policy needed)
        self.app = StudioApp(StudioConfig(object="rectangle", data_dir=str(tmp / "data"))).start()
        policy = OriginPolicy.for_bind("127.0.0.1", [self.port, self.api_port], token_mode=False)
        self.view = WebView(self.app, host="127.0.0.1", port=self.port, policy=policy)
        cfg = uvicorn.Config(create_api(self.app, policy=policy), host="127.0.0.1", port=self.api_port,
                             log_level="warning", access_log=False)
        self.http = uvicorn.Server(cfg)
        self._t = threading.Thread(target=self.http.run, daemon=True)
        self._t.start()
        self.api = f"http://127.0.0.1:{self.api_port}"
        self.page = f"http://127.0.0.1:{self.port}/"
        until(lambda: httpx.get(self.api + "/api/health").status_code == 200, 30)
        # the shipped policy (if any) loads in the background and may rebuild the scene for
        # its cameras: let that happen before the tests touch the scene
        until(lambda: self.app.snapshot()["policy"]["state"] != "loading", 120)

    def stop(self):
        self.http.should_exit = True
        self._t.join(5)
        self.view.stop()
        self.app.stop()


def until(fn, timeout: float = 30.0, every: float = 0.2):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            v = fn()
        except httpx.HTTPError:
            v = None
        if v:
            return v
        time.sleep(every)
    raise AssertionError(f"condition not met within {timeout} s")


@pytest.fixture(scope="module")
def studio(tmp_path_factory):
    s = InProcessStudio(tmp_path_factory.mktemp("ux"))
    yield s
    s.stop()


@pytest.fixture(scope="module")
def api(studio):
    with httpx.Client(base_url=studio.api, timeout=60.0, headers=HDR) as c:
        yield c


@pytest.fixture(scope="module")
def page(studio):
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path="/usr/bin/chromium", args=CHROMIUM_ARGS)
        pg = b.new_page(viewport={"width": 1100, "height": 800})
        # a loaded 2-core machine renders the 3-D view slowly (software WebGL): generous timeouts
        pg.set_default_timeout(120_000)
        pg.goto(studio.page)
        pg.get_by_role("tab", name="Goal", exact=True).wait_for(timeout=120_000)
        time.sleep(2)
        pg.evaluate("""() => { for (const e of document.querySelectorAll('div')) {
            if (e.textContent.startsWith('Software WebGL') && e.querySelector('button')) {
                e.querySelector('button').click(); return; } } }""")
        yield pg
        b.close()


def tab(page, name: str) -> None:
    page.get_by_role("tab", name=name, exact=True).click()
    time.sleep(0.3)


def click(page, name: str) -> None:
    page.get_by_role("button", name=name, exact=True).click()


def toast(page, text: str, timeout: float = 90.0) -> None:
    try:
        page.get_by_text(text).first.wait_for(timeout=timeout * 1000)
    except Exception:
        page.screenshot(path="/tmp/ux_fail.png")
        raise


def test_scene_change_during_an_api_run_refused_and_stop_from_the_page(page, api, studio):
    api.post("/api/control/take")
    # paced at 0.02 x real time, so it is still running after the page's slow clicks (software WebGL)
    assert api.post("/api/run/insert", json={"controller": "oracle", "speed": 0.02}).status_code == 200
    assert api.get("/api/run").json()["status"] == "running"
    # the API drives; the page is another client: its scene change is refused in words …
    tab(page, "Scene")
    click(page, "Randomise (next seed)")
    toast(page, "An insertion is running")
    assert api.post("/api/scene", json={}).status_code == 409
    assert api.post("/api/goal", json={"mode": "auto"}).status_code == 409
    assert api.get("/api/run").json()["status"] == "running"
    # … and its Stop is accepted although it is not driving
    tab(page, "Run")
    click(page, "Stop insertion (any client)")
    run = until(lambda: (r := api.get("/api/run").json())["status"] != "running" and r, 20)
    assert run["status"] == "aborted" and api.get("/api/state").json()["mode"] == "idle"
    until(lambda: page.get_by_role("button", name="Insert", exact=True).is_enabled(), 10)
    assert not studio.view.samples.visible and not studio.view.run_target.visible
    assert api.post("/api/scene", json={"seed": 0}).status_code == 200       # the scene is free again
    api.post("/api/control/release")


def _gizmo_gap_mm(studio) -> float:
    tcp = studio.app.snapshot()["tcp_pose"]
    return float(np.linalg.norm(np.asarray(studio.view.gizmo.position) - np.asarray(tcp[:3])) * 1000)


def _project(studio, p_world) -> tuple[float, float]:
    """World point → page pixels through the page's own camera (viser reports it)."""
    import viser.transforms as vtf

    cam = next(iter(studio.view.server.get_clients().values())).camera
    R = vtf.SO3(np.asarray(cam.wxyz)).as_matrix()          # camera → world, OpenCV axes
    pc = R.T @ (np.asarray(p_world) - np.asarray(cam.position))
    box = studio._canvas_box
    f = box["height"] / 2 / math.tan(cam.fov / 2)
    # the canvas fills the page between the left (camera) panel and the right panels
    box = studio._canvas_box
    return (box["x"] + box["width"] / 2 + f * pc[0] / pc[2], box["y"] + box["height"] / 2 + f * pc[1] / pc[2])


def test_gizmo_on_the_tcp_after_a_typed_move_and_a_small_drag_moves_a_little(page, api, studio):
    tab(page, "Teleop")
    page.get_by_text("Typed target (shows the TCP until you edit it)").click()
    for label, v in (("x (mm)", 560), ("y (mm)", -60), ("z (mm)", 160)):
        f = page.get_by_label(label, exact=True)
        f.fill(str(v))
        f.press("Enter")
    click(page, "Go")
    until(lambda: np.allclose(api.get("/api/state").json()["tcp_pose"][:3], [0.56, -0.06, 0.16], atol=0.002), 30)
    until(lambda: _gizmo_gap_mm(studio) < 2.0, 5)
    # drag: press on the gizmo's z arrow and move 10 px up
    studio._canvas_box = page.locator("canvas").first.bounding_box()
    tcp0 = np.asarray(api.get("/api/state").json()["tcp_pose"])
    x, y = _project(studio, tcp0[:3] + np.array([0.0, 0.0, 0.045]))
    page.mouse.move(x, y)
    page.mouse.down()
    for k in range(1, 6):
        page.mouse.move(x, y - 2 * k)
        time.sleep(0.05)
    page.mouse.up()
    def step_mm():
        s = api.get("/api/state").json()
        if s["target_source"] != "gizmo":
            return None
        d = np.linalg.norm(np.asarray(s["target"][:3]) - tcp0[:3]) * 1000
        return d if d > 0.1 else None
    step = until(step_mm, 20)
    time.sleep(1.0)
    step = max(step, step_mm() or 0.0)
    assert step < 25.0, f"a 10-pixel drag commanded {step:.1f} mm"
    api.post("/api/teleop/stop")


def test_recording_after_an_object_switch_lands_in_that_objects_dataset(page, api, studio):
    api.post("/api/control/take")
    assert api.post("/api/scene", json={"object": "type-c", "seed": 2}).status_code == 200
    assert api.post("/api/goal", json={"mode": "auto"}).json()["seated"]
    api.post("/api/control/release")
    tab(page, "Record")
    until(lambda: studio.view.panels["record"].dataset.value == "type-c", 10)     # what the field shows
    assert studio.view.panels["sweep"].dataset.value == "type-c"
    click(page, "Move above the goal")
    click(page, "Start recording")
    until(lambda: api.get("/api/recording").json().get("samples", 0) >= 10, 20)
    click(page, "Stop recording")
    until(lambda: not api.get("/api/recording").json()["active"], 10)
    ds = {d["name"]: d for d in api.get("/api/datasets").json()}
    assert ds["type-c"]["episodes"] == 1 and "rectangle" not in ds


def test_relabel_across_socket_placements_refused_then_undone_in_the_page(page, api):
    eid = api.get("/api/datasets/type-c/episodes").json()[0]["id"]
    before = api.get(f"/api/datasets/type-c/episodes/{eid}/frames/3").json()["delta_p"]
    api.post("/api/control/take")
    api.post("/api/scene", json={"object": "type-c", "seed": 5})
    api.post("/api/goal", json={"mode": "auto"})
    api.post("/api/control/release")
    tab(page, "Dataset")
    click(page, "Refresh list")
    until(lambda: eid[:8] in page.get_by_role("combobox", name="Episode").input_value(), 60)
    click(page, "Relabel this episode")
    toast(page, "another socket placement")
    assert api.get(f"/api/datasets/type-c/episodes/{eid}/frames/3").json()["delta_p"] == before
    page.get_by_label("Override: also episodes of another socket placement").check()
    click(page, "Relabel this episode")
    toast(page, "check them")
    moved = until(lambda: (d := api.get(f"/api/datasets/type-c/episodes/{eid}/frames/3").json()["delta_p"])
                  != before and d, 10)
    assert np.linalg.norm(np.subtract(moved, before)[:3]) > 0.01
    click(page, "Undo relabel")
    until(lambda: api.get(f"/api/datasets/type-c/episodes/{eid}/frames/3").json()["delta_p"] == before, 10)
    page.get_by_label("Override: also episodes of another socket placement").uncheck()


def test_unseated_current_goal_refused_or_registered_marked(page, api):
    api.post("/api/control/take")
    api.post("/api/scene/reset")                      # 8 cm above the hole
    api.post("/api/control/release")
    g0 = api.get("/api/goal").json()["goal"] or {"created_unix": None}
    tab(page, "Goal")
    click(page, "Register goal (current pose)")
    toast(page, "not seated in the socket")
    assert (api.get("/api/goal").json()["goal"] or {"created_unix": None})["created_unix"] == g0["created_unix"]
    page.get_by_label("Register anyway (unseated)").check()
    click(page, "Register goal (current pose)")
    g = until(lambda: (x := api.get("/api/goal").json()["goal"]) and x["created_unix"] != g0["created_unix"] and x, 30)
    assert g["seated"] is False and g["inserted"] is False
    page.get_by_text("registered anyway: the plug was NOT seated").first.wait_for(timeout=10_000)
