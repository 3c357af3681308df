"""Fast in-process checks of the studio's pieces: job states, name resolution, the gizmo
→ teleop path, the command queue's refusals."""
from __future__ import annotations

import math
import threading
import time
from types import SimpleNamespace

import numpy as np
import pytest

from studio.errors import BadRequest, Conflict, NotFound
from studio.jobs import JobManager
from studio.store import Store


def test_job_states_progress_cancel():
    jm = JobManager()
    gate = threading.Event()

    def slow(ctx):
        for i in range(100):
            ctx.progress(i, 100, "work")
            if ctx.cancel.wait(0.01):
                return {"stopped_at": i}
            gate.wait(0.0)
        return {"done": True}

    a = jm.submit("sweep", {}, slow)
    b = jm.submit("sweep", {}, lambda ctx: 1 / 0)
    c = jm.submit("sweep", {}, lambda ctx: "never")
    assert jm.cancel(c.id).state == "cancelled"          # queued: cancelled at once
    time.sleep(0.1)
    jm.cancel(a.id)
    assert jm.wait(a.id, 10).state == "cancelled" and a.result["stopped_at"] < 99
    assert jm.wait(b.id, 10).state == "failed" and "ZeroDivisionError" in b.error
    evs, done = jm.events_since(a.id, 0, 0.1)
    assert done and [e["state"] for e in evs if e["type"] == "state"] == ["queued", "running", "cancelled"]
    with pytest.raises(NotFound):
        jm.get("nope")
    jm.shutdown()


def test_store_refuses_paths(tmp_path):
    st = Store(tmp_path)
    for bad in ("../../etc/passwd", "/etc/passwd", "a/b", "x.toml", ".."):
        with pytest.raises(BadRequest):
            st.resolve_object(bad)
        with pytest.raises((BadRequest, NotFound)):
            st.dataset_dir(bad)
        with pytest.raises((BadRequest, NotFound)):
            st.checkpoint_path(bad)
    with pytest.raises(NotFound):
        st.resolve_object("no-such-thing")
    assert st.resolve_object("rectangle").name == "rectangle"
    assert st.dataset_dir("fresh", create=True).is_dir()


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    from studio.app import StudioApp, StudioConfig

    a = StudioApp(StudioConfig(data_dir=str(tmp_path_factory.mktemp("units")), render=False)).start()
    yield a
    a.stop()


def test_gizmo_drag_becomes_a_clamped_teleop_target(app):
    from studio.web import WebView, yaw_wxyz
    from web_panels.teleop import TeleopPanel

    sent = []
    view = SimpleNamespace(panels={"teleop": SimpleNamespace(send_target=lambda ev, pose: sent.append(pose))},
                           _gizmo_dragging=False)
    tilted = (math.cos(0.3), math.sin(0.3) * 0.6, 0.0, math.sin(0.3) * 0.8)   # some yaw plus a tilt
    h = SimpleNamespace(wxyz=tilted, position=np.array([0.5, 0.02, 0.2]))
    WebView._on_gizmo(view, SimpleNamespace(target=h, phase="end", client_id=3))
    assert sent and sent[0][:3] == [0.5, 0.02, 0.2]
    assert h.wxyz == pytest.approx(yaw_wxyz(sent[0][3]))                   # tilt snapped away
    # the same target through the command queue: clamped to the workspace
    r = app.call("teleop_target", "web-3", pose=[2.0, 0.0, 0.2, 0.0])
    assert r["clamped"] and r["target"][0] == pytest.approx(0.78)
    with pytest.raises(Conflict):            # another client while web-3 drives
        app.call("teleop_target", "web-4", pose=[0.5, 0.0, 0.2, 0.0])
    app.call("take_control", "web-4")
    app.call("teleop_stop", "web-4")
    assert TeleopPanel.key == "teleop"


def test_commands_refuse_bad_input(app):
    with pytest.raises(BadRequest):
        app.call("teleop_target", "web-4", pose=[float("nan"), 0, 0.2, 0])
    with pytest.raises(BadRequest):
        app.call("scene", "web-4", object="../../etc/passwd")
    with pytest.raises(Conflict):
        app.call("rec_start", "web-4")         # no goal yet
    with pytest.raises(NotFound):
        app.submit("no_such_op")


def _wait_run_end(app, timeout=60.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        run = app.snapshot()["run"]
        if run["status"] != "running":
            return run
        time.sleep(0.05)
    raise AssertionError(f"run still running after {timeout} s: {run}")


def test_gate_refuses_scene_and_goal_during_a_run_and_any_client_stops_it(app):
    """Issue 18 §1/§3: the one gate, whatever drain runs the command; stop from anyone."""
    app.call("take_control", "api")
    app.call("insert", "api", controller="oracle", speed=0.5, max_iters=40)
    time.sleep(0.3)
    for _ in range(10):                       # both drains (between and during iterations)
        with pytest.raises(Conflict, match="insertion is running"):
            app.call("scene", "api")
        with pytest.raises(Conflict, match="insertion is running"):
            app.call("goal", "api", mode="current", force=True)
        time.sleep(0.05)
    assert app.snapshot()["run"]["status"] == "running"
    # a browser that does not drive stops the API's run
    app.call("teleop_stop", "web-99")
    run = _wait_run_end(app, 20)
    snap = app.snapshot()
    assert run["status"] == "aborted" and snap["mode"] == "idle" and app.rollout is None
    app.call("insert", "api", controller="oracle", speed=0.5)
    time.sleep(0.2)
    assert app.call("run_stop", "web-98")["status"] == "stopping"
    assert _wait_run_end(app, 20)["status"] == "aborted"
    app.call("scene", "api", seed=0)          # accepted again once the run ended


def test_unseated_current_goal_refused_or_marked(app):
    app.call("take_control", "api")
    app.call("reset", "api")                  # 8 cm above the hole
    with pytest.raises(Conflict, match="not seated"):
        app.call("goal", "api", mode="current")
    g = app.call("goal", "api", mode="current", force=True)
    assert g["seated"] is False and g["inserted"] is False and "warning" in g
    assert app.snapshot()["goal"]["seated"] is False
    g = app.call("goal", "api", mode="auto")
    assert g["seated"] is True and "warning" not in g
    assert app.call("goal", "api", mode="current")["seated"] is True     # still seated after auto


def test_relabel_refused_across_socket_placements_and_undone(app, tmp_path):
    """An episode recorded at seed 0's socket, relabelled against seed 1's goal: refused;
    with override it moves (warned) and the undo brings the labels back."""
    app.call("take_control", "api")
    app.call("scene", "api", object="rectangle", seed=0)
    app.call("goal", "api", mode="auto")
    app.call("rec_start", "api", dataset="placements")
    time.sleep(1.0)
    app.call("rec_stop", "api")
    eid = app.call("ds_episodes", "api", dataset="placements")[0]["id"]
    before = app.call("ds_frame", "api", dataset="placements", episode=eid, index=1)["delta_p"]
    app.call("goal", "api", mode="auto")          # same placement, re-registered: allowed
    app.call("ds_relabel", "api", dataset="placements", episodes=[eid])
    app.call("ds_relabel_undo", "api", dataset="placements")
    app.call("scene", "api", seed=1)
    app.call("goal", "api", mode="auto")
    with pytest.raises(Conflict, match="another socket placement"):
        app.call("ds_relabel", "api", dataset="placements", episodes=[eid])
    with pytest.raises(Conflict, match="another socket placement"):
        app.call("ds_relabel", "api", dataset="placements")          # all of the object
    r = app.call("ds_relabel", "api", dataset="placements", episodes=[eid], override=True)
    assert r["other_placement"] == [eid] and "warning" in r
    moved = app.call("ds_frame", "api", dataset="placements", episode=eid, index=1)["delta_p"]
    assert np.linalg.norm(np.subtract(moved, before)[:3]) > 0.01
    app.call("ds_relabel_undo", "api", dataset="placements")
    assert app.call("ds_frame", "api", dataset="placements", episode=eid, index=1)["delta_p"] == before
    with pytest.raises(Conflict, match="Nothing to undo"):
        app.call("ds_relabel_undo", "api", dataset="placements")


def test_gizmo_drag_is_anchored_on_the_tcp_at_grab():
    """A gizmo left 110 mm away from the gripper: a 5 mm drag commands 5 mm, not a jump."""
    from web_panels.teleop import GizmoAnchor

    a = GizmoAnchor()
    tcp = [0.56, -0.06, 0.16, 0.2]
    stale = [0.50, 0.02, 0.20, 0.0]                    # where the gizmo was left
    assert a.target("start", stale, tcp) == pytest.approx(tcp)
    t = a.target("update", [0.505, 0.02, 0.20, 0.1], [0.0, 0.0, 0.0, 0.0])   # TCP at grab is kept
    assert t == pytest.approx([0.565, -0.06, 0.16, 0.3])
    t = a.target("end", [0.505, 0.02, 0.21, 0.1], tcp)
    assert t == pytest.approx([0.565, -0.06, 0.17, 0.3]) and a.grab is None


def test_teleop_recording_labelled_success_by_its_file(app):
    """A recording is one episode; the Record panel labels it through its file name."""
    app.call("take_control", "api")
    app.call("goal", "api", mode="auto")
    app.call("rec_start", "api", dataset="labelled")
    time.sleep(0.8)
    r = app.call("rec_stop", "api")
    assert len(r["files"]) == 1
    row = app.call("ds_outcome", "web-1", dataset="labelled", file=r["files"][0], outcome="success")
    assert row["outcome"] == "success"
    assert app.call("ds_episodes", "api", dataset="labelled")[0]["outcome"] == "success"
    with pytest.raises(BadRequest):
        app.call("ds_outcome", "api", dataset="labelled", file=r["files"][0], outcome="maybe")
    with pytest.raises(NotFound):
        app.call("ds_outcome", "api", dataset="labelled", file="nope.mcap", outcome="failure")


def _rest(app, timeout=30.0) -> dict:
    """The snapshot once the TCP has stopped moving (< 0.02 mm over 0.3 s of wall time)."""
    end, prev = time.monotonic() + timeout, None
    while time.monotonic() < end:
        time.sleep(0.3)
        s = app.snapshot()
        if prev is not None and max(abs(a - b) for a, b in zip(s["tcp_pose"], prev)) < 2e-5:
            return s
        prev = s["tcp_pose"]
    raise AssertionError("the arm did not come to rest")


def test_a_closed_pattern_of_jog_steps_closes(app):
    """x+, y+, x-, y- by 1 mm from the jog base: the arm rests up to the servo's dead band
    off its target, and steps re-based on the measured TCP walked off by that much each
    (bench_teleop: 4.6 mm over 18 steps); from the target they return exactly."""
    from studio.ops_teleop import jog_base

    app.call("take_control", "web-9")
    app.call("teleop_target", "web-9", pose=[0.52, 0.03, 0.22, 0.1], speed=0.05)
    s = _rest(app)
    start = s["target"]
    assert s["jog_base"] == pytest.approx(start)        # resting at its target: the base is the target
    for axis, sign in (("x", 1), ("y", 1), ("x", -1), ("y", -1)):
        base = _rest(app)["jog_base"]
        r = app.call("teleop_jog", "web-9", axis=axis, direction=sign, step_mm=1.0)
        want = list(base)
        want["xy".index(axis)] += sign * 0.001
        assert r["target"] == pytest.approx(want, abs=1e-9) and r["step_mm"] == 1.0
    s = _rest(app)
    assert s["target"] == pytest.approx(start, abs=1e-9)
    # yaw steps in degrees; a step named once becomes the studio's step
    app.call("teleop_jog", "web-9", axis="yaw", direction=-1, step_mm=5)
    assert app.snapshot()["jog_step_mm"] == 5.0
    _rest(app)
    r = app.call("teleop_jog", "web-9", axis="z", direction=1)
    assert r["step_mm"] == 5.0 and r["target"][3] == pytest.approx(start[3] - math.radians(5), abs=1e-9)
    for bad in ({"axis": "w", "direction": 1}, {"axis": "x", "direction": 2}, {"axis": "x", "direction": True},
                {"axis": "x", "direction": 1, "step_mm": 2.0}, {"axis": "x", "direction": 1, "step_mm": float("nan")}):
        with pytest.raises(BadRequest):
            app.call("teleop_jog", "web-9", **bad)
    with pytest.raises(Conflict):           # another client drives
        app.call("teleop_jog", "web-8", axis="x", direction=1)
    # a refused settings change changes nothing (the valid step in it included)
    with pytest.raises(BadRequest):
        app.call("teleop_settings", "web-9", jog_step_mm=0.5, speed=float("nan"))
    assert app.snapshot()["jog_step_mm"] == 5.0
    # the keyboard box's keys: issued per browser client, forgotten when it goes
    key = app.issue_jog_key("web-9")
    assert app.client_for_jog_key(key) == "web-9" and app.client_for_jog_key("x" * len(key)) is None
    app.drop_jog_keys("web-9")
    assert app.client_for_jog_key(key) is None
    _rest(app)
    # an arm still on its way (or held off) is jogged from where it is, never from a far target
    far = [0.60, 0.03, 0.22, 0.1]
    assert jog_base(s["tcp_pose"], far, 0.0015, 0.003) == pytest.approx(s["tcp_pose"])
    app.call("teleop_stop", "web-9")
