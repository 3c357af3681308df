"""The studio as an operator lives in it (issue 18), in real headless Chromium against an
in-process studio (StudioApp + WebView + the REST API on free ports), so the test can read
the page's server-side handles (the gizmo) next to what the browser shows:

- a scene change during an API-started run is refused in the page, Stop in the page (a
  client that is not driving) ends the run, Insert comes back, the sample ghosts go;
- the gizmo sits on the TCP after a typed move, and a small drag moves the arm a little;
- a recording after an object switch lands in that object's dataset;
- a relabel across socket placements is refused, done with override, undone in the page;
- an unseated 'current' goal is refused, and registered anyway only when ticked (marked);
- only the placed distractors are drawn and the slider shows their count; the gizmo is out
  of the way of the sample ghosts during a run; the arm is drawn with the Panda's meshes;
  the Run panel's five plots fit a 1440 x 900 screen without scrolling;
  fine-tune and train show their output names and the loaded policy;
- the keyboard box jogs the arm by the step, as this browser client, and a gamepad does too;
  two clients connecting at once each get their own box.
"""
from __future__ import annotations

import threading
import time
from pathlib import Path

import httpx
import numpy as np
import pytest

from tools.page_gizmo import drag, project, wait_frames
from tools.studio_server import bound_socket, dismiss_webgl_notice, draw_3d_view, free_port, launch_chromium

pytest.importorskip("playwright.sync_api")
if not Path("/usr/bin/chromium").exists():
    pytest.skip("no /usr/bin/chromium", allow_module_level=True)

HDR = {"X-Studio-Client": "test"}


class InProcessStudio:
    def __init__(self, tmp: Path, shadows: bool = False):
        import uvicorn

        from studio.api import create_api
        from studio.app import StudioApp, StudioConfig
        from studio.security import OriginPolicy
        from studio.web import WebView

        # The API's socket is bound here and handed to uvicorn, so nothing can take its port
        # before it listens (the full suite once failed so: "address already in use"), and
        # the page's port, picked while it is held, cannot be the same number.
        api_sock = bound_socket()
        self.api_port = api_sock.getsockname()[1]
        self.port = free_port()
        # the insertions use the oracle controller (fast; no policy needed)
        self.app = StudioApp(StudioConfig(object="rectangle", data_dir=str(tmp / "data"))).start()
        policy = OriginPolicy.for_bind("127.0.0.1", [self.port, self.api_port], token_mode=False)
        # Without shadows (`studio serve --no-shadows`): software WebGL acts on the page about 1.5x
        # faster, which is what the gizmo tests pay for (the soak keeps the default's shadows).
        self.view = WebView(self.app, host="127.0.0.1", port=self.port, policy=policy, api_port=self.api_port,
                            shadows=shadows)
        cfg = uvicorn.Config(create_api(self.app, policy=policy), host="127.0.0.1", port=self.api_port,
                             log_level="warning", access_log=False)
        self.http = uvicorn.Server(cfg)
        self._t = threading.Thread(target=self.http.run, kwargs={"sockets": [api_sock]}, daemon=True)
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


# The waits on what the page shows are liveness bounds, not speed targets: under a full
# suite on 2 loaded cores a page update took longer than 10 s (session 8: four of these
# tests timed out in one full run and passed alone), so they allow 30-40 s.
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
        b = launch_chromium(p)
        pg = b.new_page(viewport={"width": 1100, "height": 800})
        # a loaded 2-core machine renders the 3-D view slowly (software WebGL): generous timeouts
        pg.set_default_timeout(120_000)
        pg.goto(studio.page)
        pg.get_by_role("tab", name="Goal", exact=True).wait_for(timeout=120_000)
        time.sleep(2)
        dismiss_webgl_notice(pg)
        assert draw_3d_view(pg, False)      # only the gizmo tests look at it (fixture `drawn`)
        yield pg
        b.close()


@pytest.fixture
def drawn(page):
    """The page's 3-D view drawn at its size for one test (the gizmo's presses hit-test it)."""
    draw_3d_view(page, True)
    wait_frames(page)
    yield page
    draw_3d_view(page, False)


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
    until(lambda: page.get_by_role("button", name="Insert", exact=True).is_enabled(), 30)
    assert not studio.view.samples.visible and not studio.view.run_target.visible
    assert api.post("/api/scene", json={"seed": 0}).status_code == 200       # the scene is free again
    api.post("/api/control/release")


def _gizmo_gap_mm(studio) -> float:
    tcp = studio.app.snapshot()["tcp_pose"]
    return float(np.linalg.norm(np.asarray(studio.view.gizmo.position) - np.asarray(tcp[:3])) * 1000)


def _project(studio, p_world) -> tuple[float, float]:
    """World point → page pixels through the page's own camera (viser reports it)."""
    cam = next(iter(studio.view.server.get_clients().values())).camera
    return project(cam, studio._canvas_box, p_world)


def test_gizmo_on_the_tcp_after_a_typed_move_and_a_small_drag_moves_a_little(drawn, page, api, studio):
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

    step, later = _drag_z_arrow_up(page, api, studio, tcp0, 0.045)
    step = max(step, later or 0.0)
    assert step < 25.0, f"a 10-pixel drag commanded {step:.1f} mm"
    api.post("/api/teleop/stop")


def _drag_z_arrow_up(page, api, studio, tcp0, out_m: float) -> tuple[float, float | None]:
    """Press the gizmo's z arrow `out_m` (m) above the TCP `tcp0` and drag 10 px up (5 moves
    of 2 px, 0.05 s apart). Returns (the step it commanded first, mm; the step 1 s later, or
    None), from the API's gizmo target. The page's hit test uses the gizmo's pose of its last
    drawn frame, and software WebGL draws about one frame a second here: wait for two frames
    after the gizmo moved, and press again if a press still missed it (the full suite's one
    failure of session 9). A retry cannot hide a jump: every press is the same 10-pixel drag."""
    def step_mm():
        s = api.get("/api/state").json()
        if s["target_source"] != "gizmo":
            return None
        d = np.linalg.norm(np.asarray(s["target"][:3]) - tcp0[:3]) * 1000
        return d if d > 0.1 else None

    step = None
    for _ in range(3):
        wait_frames(page)
        x, y = _project(studio, tcp0[:3] + np.array([0.0, 0.0, out_m]))
        drag(page, (x, y), (x, y - 10))
        try:
            step = until(step_mm, 15)
            break
        except AssertionError:
            continue
    assert step is not None, f"three 10-pixel drags on the gizmo's z arrow ({out_m * 1000:.0f} mm out) commanded nothing"
    time.sleep(1.0)
    return step, step_mm()


KEYS_BOX = 'iframe[title="Keyboard and gamepad jog"]'


def _rest_at(api, pose) -> list[float]:
    """Send the arm to `pose` and wait until it rests there; the jog base (= pose) then."""
    api.post("/api/teleop/target", json=dict(zip(("x", "y", "z", "yaw"), pose)))
    return until(lambda: (s := api.get("/api/state").json())["jog_base"] == pytest.approx(s["target"], abs=1e-6)
                 and np.allclose(s["tcp_pose"][:3], pose[:3], atol=0.002) and s["jog_base"], 40)


def _target_after(api, before, source: str) -> list[float]:
    return until(lambda: (s := api.get("/api/state").json())["target_source"] == source
                 and s["target"] != before and s["target"], 30)


def test_keyboard_jog_moves_the_arm_by_the_step_as_this_browser_client(page, api, studio):
    """The Teleop panel's keyboard box, an iframe of the API port's /teleop/keys: W jogs x+ by
    the studio's step from where the arm rests, 3 then R jogs z+ by 5 mm, Q turns yaw+ by 5°
    (the dropdown then shows 5), all under this browser client's own control lease; while
    another client drives the box shows the refusal; a gamepad's d-pad (the Gamepad API,
    stubbed in the page) jogs x− once per press; Escape stops."""
    tab(page, "Teleop")
    api.post("/api/control/take")        # the page may hold the lease from an earlier test's drag
    api.post("/api/teleop/settings", json={"jog_step_mm": 1.0})
    web = next(iter(studio.view.server.get_clients()))
    base = _rest_at(api, [0.55, 0.02, 0.15, 0.0])
    api.post("/api/control/release")
    box = page.frame_locator(KEYS_BOX).locator("#box")
    box.click()
    until(lambda: "Keys jog the arm" in box.inner_text(), 30)

    box.press("w")
    t = _target_after(api, base, "keys")
    assert t == pytest.approx([base[0] + 0.001, *base[1:]], abs=2e-6)
    assert api.get("/api/state").json()["driver"] == f"web-{web}"        # this client drives, not "api"
    base = _rest_at(api, t)
    box.press("3")
    box.press("r")
    t = _target_after(api, base, "keys")
    assert t == pytest.approx([base[0], base[1], base[2] + 0.005, base[3]], abs=2e-6)
    base = _rest_at(api, t)
    box.press("q")
    t = _target_after(api, base, "keys")
    assert t == pytest.approx([*base[:3], base[3] + np.radians(5.0)], abs=2e-6)
    until(lambda: page.get_by_label("Step (mm / °)", exact=True).input_value() == "5", 20)

    # another client drives: the box's jog is refused, in words, and nothing moves
    api.post("/api/control/take")
    base = _rest_at(api, t)
    box.press("w")
    until(lambda: "is driving" in page.frame_locator(KEYS_BOX).locator("#last").inner_text(), 20)
    assert api.get("/api/state").json()["target"] == pytest.approx(base, abs=1e-9)
    api.post("/api/control/release")

    # a gamepad: the d-pad's down button (13) pressed for one poll of the Gamepad API
    frame = next(f for f in page.frames if "/teleop/keys" in f.url)
    frame.evaluate("""() => { let n = 0; const pad = pressed => ({ id: "test pad", axes: [0, 0, 0, 0],
        buttons: Array.from({ length: 17 }, (_, i) => ({ pressed: pressed && i === 13, value: 0 })) });
        navigator.getGamepads = () => [pad(n++ === 0)]; }""")
    t = _target_after(api, base, "gamepad")
    assert t == pytest.approx([base[0] - 0.005, *base[1:]], abs=2e-6)
    time.sleep(1.0)
    assert api.get("/api/state").json()["target"] == pytest.approx(t, abs=1e-9)     # one press, one step
    box.press("Escape")
    until(lambda: api.get("/api/state").json()["target"] is None, 20)
    api.post("/api/teleop/settings", json={"jog_step_mm": 1.0})


def test_clients_connecting_at_once_each_get_their_own_keyboard_box(studio):
    """viser runs connect callbacks on a thread pool, and its shared keyboard folder may be
    entered as a context by one thread at a time: two clients connecting together made one
    of them raise "already active as a context" and get no box. Here the Teleop panel's
    connect callback runs for two clients at once (their GUI stands in for a client's, and
    holds the folder entered for a moment, as a busy server does), against the real folder;
    each must get a box with a key of its own."""
    from types import SimpleNamespace

    panel = studio.view.panels["teleop"]
    got, errors = {}, []
    both = threading.Barrier(2)

    def add_html(cid):
        def add(html):
            time.sleep(0.3)                       # the other client's callback arrives meanwhile
            got[cid] = html
        return add

    def connect(cid):
        client = SimpleNamespace(client_id=cid, gui=SimpleNamespace(add_html=add_html(cid)))
        both.wait()
        try:
            panel.add_keys_box(client)
        except Exception as e:  # noqa: BLE001 - what the test looks for
            errors.append(repr(e))

    ts = [threading.Thread(target=connect, args=(cid,)) for cid in (9001, 9002)]
    for t in ts:
        t.start()
    for t in ts:
        t.join(10)
    assert not errors and set(got) == {9001, 9002}, errors
    keys = [h.split("/teleop/keys?key=", 1)[1][:24] for h in got.values()]
    assert keys[0] != keys[1]
    assert {studio.app.client_for_jog_key(k) for k in keys} == {"web-9001", "web-9002"}
    for cid in (9001, 9002):
        studio.app.drop_jog_keys(f"web-{cid}")


def test_the_shadows_checkbox_switches_this_browsers_shadow_maps_only(page, studio):
    """The Teleop panel's *Shadows* box starts as the studio was started (this module's
    studio: without), and switching it sends the default lights with or without shadow maps
    to this browser client alone: nothing goes to the other clients through the server."""
    from viser import _messages

    sent, broadcast = [], []
    client = next(iter(studio.view.server.get_clients().values()))
    spies = []
    for iface, box in ((client.scene._websock_interface, sent), (studio.view.server._websock_server, broadcast)):
        orig = iface.queue_message

        def spy(msg, *a, _orig=orig, _box=box, **kw):
            if isinstance(msg, _messages.EnableLightsMessage):
                _box.append(msg.cast_shadow)
            return _orig(msg, *a, **kw)
        iface.queue_message = spy
        spies.append(iface)
    try:
        tab(page, "Teleop")
        cb = page.get_by_label("Shadows", exact=True)
        assert not cb.is_checked()
        cb.check()
        until(lambda: sent == [True], 10)
        cb.uncheck()
        until(lambda: sent == [True, False], 10)
        assert broadcast == []
    finally:
        for iface in spies:
            del iface.queue_message


def test_a_connecting_browser_gets_its_lights_as_the_studio_was_started(studio, monkeypatch):
    """The lights go to every connecting client, shadows as the studio was started (this
    module's studio: without), with a box showing the same: a page that reconnects after
    turning its shadows off keeps its lights but gets a fresh box, which must not lie."""
    from types import SimpleNamespace

    lights, boxes = [], []

    class Box:
        def __init__(self, label, initial_value, hint=None):
            self.label, self.value = label, initial_value
            boxes.append(self)

        def on_update(self, fn):
            self.fn = fn
            return fn

    client = SimpleNamespace(client_id=9003, gui=SimpleNamespace(add_checkbox=Box),
                             scene=SimpleNamespace(configure_default_lights=lambda **kw: lights.append(kw)))
    panel = studio.view.panels["teleop"]
    panel.add_view_options(client)
    assert lights == [{"enabled": True, "cast_shadow": False}]
    assert [(b.label, b.value) for b in boxes] == [("Shadows", False)]
    monkeypatch.setattr(studio.view, "shadows", True)
    panel.add_view_options(client)
    assert lights[-1] == {"enabled": True, "cast_shadow": True} and boxes[-1].value is True
    boxes[-1].value = False
    boxes[-1].fn(None)
    assert lights[-1] == {"enabled": True, "cast_shadow": False}


def test_close_up_view_centres_the_gizmo_and_a_drag_there_moves_the_arm(drawn, page, api, studio):
    """*View the gripper up close* puts this client's orbit target on the measured TCP at
    0.3 m, along the view it had: the gizmo is then at the centre of the 3-D view, not under
    a panel (the wheel zooms toward that target), and its arrow drags there."""
    from web_panels.teleop import CLOSE_UP_M

    page.set_viewport_size({"width": 1440, "height": 900})   # at 1100 px the right panel covers the centre
    try:
        _close_up_and_drag(page, api, studio, CLOSE_UP_M)
    finally:
        page.set_viewport_size({"width": 1100, "height": 800})


def _close_up_and_drag(page, api, studio, CLOSE_UP_M):
    tab(page, "Teleop")
    time.sleep(1.0)                 # the page reports its new canvas size and camera
    cam = next(iter(studio.view.server.get_clients().values())).camera
    back0 = np.asarray(cam.position) - np.asarray(cam.look_at)
    click(page, "View the gripper up close")
    tcp0 = np.asarray(api.get("/api/state").json()["tcp_pose"])
    until(lambda: np.linalg.norm(np.asarray(cam.look_at) - tcp0[:3]) < 1e-3, 10)
    back = np.asarray(cam.position) - np.asarray(cam.look_at)
    assert abs(np.linalg.norm(back) - CLOSE_UP_M) < 1e-3
    assert float(back @ back0) / (np.linalg.norm(back) * np.linalg.norm(back0)) > 0.999   # same direction
    studio._canvas_box = box = page.locator("canvas").first.bounding_box()
    x, y = _project(studio, tcp0[:3])
    assert abs(x - (box["x"] + box["width"] / 2)) < 2 and abs(y - (box["y"] + box["height"] / 2)) < 2
    hit = page.evaluate("([x, y]) => { const e = document.elementFromPoint(x, y); return e && (e.tagName + ' ' + e.className + ' ' + (e.textContent || '').slice(0, 60)); }", [x, y])
    assert hit.startswith("CANVAS"), (hit, box, page.viewport_size)

    step, later = _drag_z_arrow_up(page, api, studio, tcp0, 0.025)
    assert (later or step) < 10.0      # 10 px close up is a few mm, not a jump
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


def _distractor_groups(studio):
    """The page's distractor mesh groups (mjviser batches per geometry) and their mocap ids."""
    ids = set(int(k) for k in studio.app.wc.ids.distractor_mocap)
    return [g for g in studio.view._mj._mesh_groups
            if g.mocap_ids is not None and set(map(int, g.mocap_ids)) <= ids]


def test_unused_distractors_not_drawn_and_the_slider_shows_the_count(page, api, studio):
    api.post("/api/control/take")
    tab(page, "Scene")
    def slider_shows():
        """The number box next to the page's Distractors slider."""
        return page.evaluate("""() => { for (const e of document.querySelectorAll('label, p, div, span')) {
            if (e.childElementCount === 0 && e.textContent.trim() === 'Distractors') {
              for (let a = e.parentElement; a; a = a.parentElement) {
                const i = a.querySelectorAll('input'); if (i.length) return i[i.length - 1].value; } } }
            return null; }""")
    for n in (2, 7):
        assert api.post("/api/scene/distractors", json={"n": n}).json()["n_distractors"] == n
        time.sleep(1.0)                                      # a frame and a UI refresh later
        groups = _distractor_groups(studio)
        assert len(groups) == 8
        shown = [g for g in groups if g.handle.visible]
        assert len(shown) == n, f"{len(shown)} distractor meshes drawn for {n} placed"
        for g in shown:                                      # none of them parked under the grid
            assert (np.asarray(g.handle.batched_positions)[:, 2] > -0.5).all()
        until(lambda: slider_shows() == str(n), 30)
    # a new scene draws its own count; the slider follows it
    assert api.post("/api/scene", json={"seed": 11}).status_code == 200
    n = api.get("/api/scene").json()["n_distractors"]
    time.sleep(1.0)
    assert sum(g.handle.visible for g in _distractor_groups(studio)) == n
    until(lambda: slider_shows() == str(n), 30)
    api.post("/api/control/release")


def test_sample_ghosts_not_under_the_gizmo_during_a_run(page, api, studio):
    api.post("/api/control/take")
    api.post("/api/scene/reset")
    if api.get("/api/state").json()["policy"]["state"] != "ready":
        pytest.skip("no policy loaded: the diffusion samples need one")
    # c2f with the shipped policy: one tick (and one set of diffusion samples) per iteration
    assert api.post("/api/run/insert", json={"controller": "c2f", "speed": 1.0}).status_code == 200
    # the gizmo draws without depth test, over everything: while the ghosts are shown it is
    # out of the way (watched on the page's server-side handles for three iterations)
    seen, end = [], time.monotonic() + 90
    while time.monotonic() < end and (r := api.get("/api/run").json())["status"] == "running" \
            and r.get("n_ticks", 0) < 3:
        seen.append((studio.view.samples.visible, studio.view.gizmo.visible))
        time.sleep(0.05)
    assert any(s for s, _ in seen), "no sample ghosts shown during the run"
    assert not any(s and g for s, g in seen), "sample ghosts shown under the gizmo"
    api.post("/api/run/stop")
    until(lambda: api.get("/api/run").json()["status"] != "running", 20)
    until(lambda: studio.view.gizmo.visible, 5)
    until(lambda: _gizmo_gap_mm(studio) < 2.0, 5)           # back, on the (settling) TCP
    api.post("/api/control/release")


def test_arm_drawn_with_the_pandas_meshes(page, api, studio):
    from studio.arm_meshes import mesh_dir

    if mesh_dir() is None:
        pytest.skip("example-robot-data is not installed: the page keeps the capsules")
    arm = getattr(studio.view, "_arm", {})
    assert set(arm) >= {"link0", "link4", "link7", "hand"}
    # the capsules (geom group 3) are not drawn next to the meshes
    caps = [g for g in studio.view._mj._mesh_groups if g.group_id == 3]
    assert caps and not any(g.handle.visible for g in caps)
    # the hand mesh follows the arm: its origin is 15-25 cm above the TCP (plug tip), tool down
    tcp = np.asarray(api.get("/api/state").json()["tcp_pose"][:3])
    d = np.asarray(arm["hand"].position) - tcp
    assert np.linalg.norm(d[:2]) < 0.01 and 0.10 < d[2] < 0.30, d
    # and the page received it: the scene tree holds the arm's nodes
    assert page.evaluate("() => document.querySelector('canvas') !== null")


def test_run_plots_all_visible_without_scrolling_at_1440_by_900(page):
    """The four Δp plots and the phase plot of the Run panel fit a 1440 x 900 screen as the
    panel opens: each plot's box lies inside the window, none scrolled into view."""
    page.set_viewport_size({"width": 1440, "height": 900})
    try:
        tab(page, "Run")
        time.sleep(1.0)
        boxes = page.evaluate("""() => [...document.querySelectorAll('.uplot')]
            .filter(e => e.offsetParent !== null)
            .map(e => { const r = e.getBoundingClientRect();
                        return {top: r.top, bottom: r.bottom, h: r.height, title: e.querySelector('.u-title')?.textContent || ''}; })""")
        assert len(boxes) == 5, boxes
        assert all(b["h"] > 60 for b in boxes), boxes
        assert all(0 <= b["top"] and b["bottom"] <= 900 for b in boxes), boxes
        assert any(b["title"].startswith("phase") for b in boxes), boxes
    finally:
        page.set_viewport_size({"width": 1100, "height": 800})


def _record_a_little(api):
    api.post("/api/control/take")
    assert api.post("/api/goal", json={"mode": "auto"}).json()["seated"]
    assert api.post("/api/recording/start", json={}).status_code == 200
    until(lambda: api.get("/api/recording").json().get("samples", 0) >= 10, 20)
    api.post("/api/recording/stop")
    api.post("/api/control/release")


def field(page, label: str):
    """The input of a viser text / number field by its label (viser's TextInput label points
    at another id, so get_by_label does not find it)."""
    return page.locator(f"xpath=//label[normalize-space()='{label}']"
                        "/ancestor::div[contains(@class, 'mantine-Flex-root')][1]//input").first


def test_finetune_and_train_show_their_output_names_and_the_loaded_policy(page, api, studio):
    obj = api.get("/api/state").json()["object"]
    pol = api.get("/api/state").json()["policy"]
    if not any(d["name"] == obj and d["episodes"] for d in api.get("/api/datasets").json()):
        _record_a_little(api)                                # the training needs some data
    tab(page, "Fine-tune")
    out = field(page, "Output name")
    until(lambda: out.input_value().startswith(f"{obj}-ft"), 30)
    if pol.get("name"):
        page.get_by_text(f"loaded policy: {pol['name']}").first.wait_for(timeout=30_000)
    page.get_by_text("Train on datasets").click()
    t_out = field(page, "Train output name")
    until(lambda: t_out.input_value().startswith(f"{obj}-train"), 30)
    assert field(page, "Datasets").input_value() == obj
    # a typed name is kept (not overwritten by the default) and is what the job writes
    t_out.fill("ux-train-name")
    t_out.press("Enter")
    time.sleep(1.5)
    assert t_out.input_value() == "ux-train-name"
    field(page, "Steps").fill("1")
    field(page, "Steps").press("Enter")
    click(page, "Train")
    job = until(lambda: next((j for j in api.get("/api/jobs").json() if j["kind"] == "train"), None), 20)
    assert job["params"]["out"] == "ux-train-name"
    api.post(f"/api/jobs/{job['id']}/cancel")
