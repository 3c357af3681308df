"""rerun's web viewer, bundled in rerun-sdk, serves a rollout recording offline on loopback
(`rerun --serve-web`, as tools/rerun_screenshot.py and docs/DATASET_VIEW.md use it): the page,
its JS and its wasm come from the local server, analytics off (a private config that says
so), the recording's relay listens on 127.0.0.1 only, and the server is gone when stopped.
The recording carries its blueprint (one trial, several trials), read back with rerun's reader.
HTTP only: the browser part is the screenshot tool's (minutes under swiftshader)."""
from __future__ import annotations

import socket

import numpy as np
from rrd_blueprint import assert_rollout_blueprint, recording_entities, view_entities

from data.rerun_export import ROLLOUT_TABS, blueprint_views, record_trials
from tools.rerun_screenshot import WebViewer, pb, trial_ticks, unpb


def _trial(k: int, spread: bool = False) -> dict:
    rng = np.random.default_rng(k)
    ticks = [{"t_sim": 0.1 * (i + 1), "phase": [1, 2, 3][i], "p_meas": [0.5, 0.0, 0.1, 0.0],
              "delta_p_pred": [0.01, 0.0, -0.02, 0.1], "delta_p_true": [0.012, 0.001, -0.02, 0.09],
              "samples": rng.normal(0, 0.01, (4, 4)), **({"spread": [0.001, 0.002, 0.001, 0.01]} if spread else {})}
             for i in range(3)]
    images = [(np.full((8, 8, 3), 40 * i, np.uint8), np.full((8, 8, 3), 80, np.uint8)) for i in range(3)]
    return {"trial": k, "ticks": ticks, "goal": [0.5, 0.0, 0.0, 0.0], "object_name": "usb-3", "images": images,
            "success": True}


def _tiny_rrd(path, n: int = 1, spread: bool = False):
    return record_trials(path, [_trial(k, spread) for k in range(n)])


def _listening(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(2)
        return s.connect_ex(("127.0.0.1", port)) == 0


def test_bundled_web_viewer_serves_page_js_and_wasm_locally_with_analytics_off(tmp_path):
    rrd = _tiny_rrd(tmp_path / "tiny.rrd")
    trial, ticks, entities = trial_ticks(rrd)
    assert trial == "/trials/000_usb-3" and [ph for _, ph in ticks] == [1, 2, 3]
    assert {f"{trial}/wrist_a", f"{trial}/wrist_b", f"{trial}/summary"} <= entities

    with WebViewer(rrd, tmp_path / "home") as srv:
        status, headers, html = srv.get("/")
        assert status == 200 and headers["Content-Type"].startswith("text/html"), headers
        for needle in (b"re_viewer.js", b"./re_viewer_bg.wasm", b'<meta name="rerun-analytics" content="off"'):
            assert needle in html, needle
        status, _, js = srv.get("/re_viewer.js")
        assert status == 200 and b"class WebHandle" in js and b"viewer_state()" in js
        status, headers, wasm = srv.get("/re_viewer_bg.wasm", timeout=60)
        assert status == 200 and headers["Content-Type"] == "application/wasm", headers
        assert wasm[:4] == b"\0asm" and len(wasm) == int(headers["rerun-final-length"]) > 10_000_000
        assert _listening(srv.grpc), "the recording's gRPC relay is not listening on 127.0.0.1"
        assert srv.page_url().startswith(f"http://127.0.0.1:{srv.web}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A")
        assert "failed to load analytics config" not in srv.log(), srv.log()[-2000:]
    assert srv.proc.poll() is not None
    assert not _listening(srv.web) and not _listening(srv.grpc)


def test_viewer_control_fields_round_trip():
    # SetTimeCursorRequest as the screenshot tool sends it: timeline = 2, time = 3, play_state = 5
    msg = unpb(pb(6, pb(2, pb(1, "sim_time")) + pb(3, pb(1, 2_770_000_000)) + pb(5, 1)))
    inner = unpb(msg[6][0])
    assert unpb(inner[2][0])[1] == [b"sim_time"] and unpb(inner[3][0])[1] == [2_770_000_000] and inner[5] == [1]
    assert unpb(pb(1, -5))[1] == [-5]


def test_recording_carries_its_blueprint_one_trial(tmp_path):
    rrd = _tiny_rrd(tmp_path / "one.rrd", spread=True)
    views = assert_rollout_blueprint(rrd, ["trials/000_usb-3"])
    assert sorted(v["class"] for v in views) == ["2D", "2D", "3D", "TextDocument"] + ["TimeSeries"] * 5
    # the check can fail: a 3D view of the whole trial (rerun's default) would hold the wrist images
    paths, images, _ = recording_entities(rrd)
    assert images == {"/trials/000_usb-3/wrist_a", "/trials/000_usb-3/wrist_b"}
    assert images <= view_entities({"origin": "/trials", "query": ["$origin/**"]}, paths)
    assert not images & view_entities({"origin": "/trials", "query": ["+ $origin/**", "- /trials/000_usb-3/wrist_a",
                                                                      "-/trials/000_usb-3/wrist_b"]}, paths)


def test_recording_carries_its_blueprint_several_trials(tmp_path):
    rrd = _tiny_rrd(tmp_path / "three.rrd", n=3)
    views = assert_rollout_blueprint(rrd, [f"trials/{k:03d}_usb-3" for k in range(3)])
    assert len(views) == 1 + 3 * 9, [(v["class"], v["origin"]) for v in views]


def test_a_long_evaluation_opens_with_its_failures_tabbed_and_every_trial_in_the_overview(tmp_path):
    # 30 trials, 3 failed late: 24 tabs (the failures first), not 30; all 30 in the 3D overview
    failed = {5, 27, 29}
    trials = [{**_trial(k), "success": k not in failed} for k in range(30)]
    rrd = record_trials(tmp_path / "thirty.rrd", trials)
    views = blueprint_views(rrd)
    assert len(views) == 1 + ROLLOUT_TABS * 9, len(views)
    tabbed = {v["origin"].strip("/").split("/")[1] for v in views if v["class"] == "3D" and v["origin"] != "/trials"}
    passed = [k for k in range(30) if k not in failed]
    want = {f"{k:03d}_usb-3" for k in [*sorted(failed), *passed[:ROLLOUT_TABS - len(failed)]]}
    assert tabbed == want, sorted(tabbed ^ want)
    paths, _, _ = recording_entities(rrd)
    overview = [v for v in views if v["class"] == "3D" and v["origin"] == "/trials"]
    assert len(overview) == 1 and overview[0]["name"] == "all 30 trials: world"
    assert {f"/trials/{k:03d}_usb-3/world/tcp" for k in range(30)} <= view_entities(overview[0], paths)


def test_a_recording_without_blueprint_reads_back_no_views(tmp_path):
    import rerun as rr

    rec = rr.RecordingStream("easyinsert_studio_rollouts", default_enabled=True)
    rec.save(tmp_path / "plain.rrd")
    rec.log("trials/000_usb-3/phase", rr.Scalars(1.0))
    rec.flush()
    rec.disconnect()
    assert blueprint_views(tmp_path / "plain.rrd") == []
