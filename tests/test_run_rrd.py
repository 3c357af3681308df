"""The studio's "save to rerun" (Run panel button, POST /api/run/rrd): an insertion run in a
real `studio serve` (tiny diffusion policy, c2f controller) is saved as an .rrd with the same
entities `studio eval --rrd` logs and its blueprint, read back with rerun's own reader; refused before any
run and while one runs; downloadable over the API."""
from __future__ import annotations

import time

import pytest
from rrd_blueprint import assert_rollout_blueprint

from tools.studio_server import StudioServer, tiny_checkpoint


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("run_rrd")
    s = StudioServer(tmp, checkpoint=tiny_checkpoint(tmp / "tiny.safetensors"), headless=True).wait()
    yield s
    s.stop()


@pytest.fixture(scope="module")
def api(server):
    with server.client() as c:
        end = time.monotonic() + 60
        while c.get("/api/state").json()["policy"]["state"] != "ready":
            assert time.monotonic() < end, "the tiny policy did not load"
            time.sleep(0.2)
        yield c


def _wait_run_end(api, timeout=90.0) -> dict:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        r = api.get("/api/run").json()
        if r["status"] not in ("running", "idle"):
            return r
        time.sleep(0.2)
    raise AssertionError("the insertion did not end")


def test_save_before_any_run_is_refused(api):
    r = api.post("/api/run/rrd", json={})
    assert r.status_code == 409 and "Insert" in r.json()["detail"], r.text


def test_saved_run_has_the_eval_entities(api, server, tmp_path):
    from rerun.chunk import RrdReader

    r = api.post("/api/run/insert", json={"controller": "c2f", "seed": 4, "speed": 0.0, "max_iters": 3})
    assert r.status_code == 200, r.text
    run = _wait_run_end(api)
    n = run["summary"]["steps"]
    assert n >= 1
    r = api.post("/api/run/rrd", json={"name": "try-1"})
    assert r.status_code == 200, r.text
    ans = r.json()
    path = server.data_dir / "rollouts" / "try-1.rrd"
    assert ans["name"] == "try-1" and ans["iterations"] == n and path.is_file()
    summary = RrdReader(path).store().summary()
    base = ans["entity"]
    assert base.startswith("trials/000_")
    for needle in (f"{base}/wrist_a rows={n}", f"{base}/wrist_b rows={n}", f"{base}/world/tcp rows={n}",
                   f"{base}/world/goal", f"{base}/world/socket", f"{base}/world/samples rows={n}",
                   f"{base}/delta_p/pred/dx_mm rows={n}", f"{base}/delta_p/true/dpsi_deg rows={n}",
                   f"{base}/phase rows={n}", f"{base}/summary"):
        assert needle in summary, (needle, summary[:3000])
    assert_rollout_blueprint(path, [base])
    # the same name again is refused (nothing overwritten); the file downloads over the API
    assert api.post("/api/run/rrd", json={"name": "try-1"}).status_code == 409
    d = api.get("/api/run/rrd/try-1")
    assert d.status_code == 200 and d.content == path.read_bytes()
    assert api.get("/api/run/rrd/nope").status_code == 404
    assert not list(path.parent.glob("*.tmp"))


def test_save_while_running_is_refused(api):
    r = api.post("/api/run/insert", json={"controller": "c2f", "seed": 5, "speed": 0.5, "max_iters": 3})
    assert r.status_code == 200, r.text
    r = api.post("/api/run/rrd", json={})
    assert r.status_code == 409 and "running" in r.json()["detail"], r.text
    api.post("/api/run/stop")
    _wait_run_end(api)
