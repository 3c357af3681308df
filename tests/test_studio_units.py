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
