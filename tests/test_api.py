"""The studio's HTTP API over real HTTP against a real `studio serve` (one per module):
every endpoint, bad requests answered 4xx with a message, and a bounded schemathesis fuzz
of /openapi.json that must find no 5xx."""
from __future__ import annotations

import json
import time
from pathlib import Path

import httpx
import pytest

from tools.studio_server import StudioServer, tiny_checkpoint, wait_job

HEX = Path(__file__).parent / "data" / "hex-12.toml"


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("studio_api")
    ckpt = tiny_checkpoint(tmp / "tiny.safetensors")
    s = StudioServer(tmp, checkpoint=ckpt, headless=True).wait()
    yield s
    s.stop()


@pytest.fixture(scope="module")
def api(server):
    # Scripts name themselves on state-changing requests (or send JSON); see test_security.py
    with server.client() as c:
        # policy loads in the background
        for _ in range(120):
            if c.get("/api/health").json()["policy"]["state"] != "loading":
                break
            time.sleep(0.25)
        yield c


def bad(r: httpx.Response, code: int | tuple = (400, 404, 409, 422)) -> str:
    codes = (code,) if isinstance(code, int) else code
    assert r.status_code in codes, (r.status_code, r.text)
    detail = r.json()["detail"]
    assert detail, "a refusal must say why"
    return json.dumps(detail)


def test_health_and_openapi(api):
    h = api.get("/api/health").json()
    assert h["ok"] and h["object"] == "rectangle"
    assert h["policy"]["state"] == "ready" and h["policy"]["name"] == "tiny"
    spec = api.get("/openapi.json").json()
    assert len(spec["paths"]) >= 20
    st = api.get("/api/state").json()
    assert len(st["tcp_pose"]) == 4 and st["mode"] == "idle"
    # The workcell shows the loaded policy the views it was trained on.
    assert st["camera"] == h["policy"]["camera"] == {"image_size": 96, "cam_fovy_deg": 50.0, "cam_offsamples": 2}


def test_objects_and_scene(api):
    names = {o["name"] for o in api.get("/api/objects").json()}
    assert {"rectangle", "usb-1", "hdmi"} <= names
    r = api.post("/api/objects", json={"toml": HEX.read_text()})
    assert r.status_code == 201 and r.json()["name"] == "hex-12" and r.json()["notes"] == []
    r = api.post("/api/objects", json={"toml": HEX.read_text().replace("symmetry = 6", "symmetry = 3")
                                       .replace('name = "hex-12"', 'name = "hex-12-as-3"')})
    assert r.status_code == 201 and r.json()["symmetry"] == 6 and "symmetry = 6" in r.json()["notes"][0]
    assert "hex-12" in {o["name"] for o in api.get("/api/objects").json()}
    assert "symmetry" in bad(api.post("/api/objects", json={"toml": HEX.read_text().replace("symmetry = 6", "symmetry = -3")}), 422)
    bad(api.post("/api/objects", json={"toml": "not toml ["}), 422)

    s = api.post("/api/scene", json={"object": "hex-12", "seed": 3}).json()
    assert s["object"] == "hex-12" and s["seed"] == 3 and s["symmetry"] == 6
    assert api.get("/api/scene").json()["object"] == "hex-12" and s["object_notes"] == []
    # the loader's note on a file it changed travels with the scene, so the page can show it
    s3 = api.post("/api/scene", json={"object": "hex-12-as-3", "seed": 3}).json()
    assert s3["symmetry"] == 6 and "symmetry = 6" in s3["object_notes"][0]
    assert api.get("/api/scene").json()["object_notes"] == s3["object_notes"]
    api.post("/api/scene", json={"object": "hex-12", "seed": 3})
    s2 = api.post("/api/scene", json={}).json()          # next seed, same object
    assert s2["seed"] == 4 and s2["socket_pose"] != s["socket_pose"]
    assert api.post("/api/scene/distractors", json={"n": 2}).json()["n_distractors"] == 2
    assert len(api.post("/api/scene/reset").json()["tcp_pose"]) == 4
    assert api.post("/api/scene", json={"object": "rectangle", "seed": 0}).json()["object"] == "rectangle"

    assert "path" in bad(api.post("/api/scene", json={"object": "../../etc/passwd"}), 400)
    bad(api.post("/api/scene", json={"object": "no-such-object"}), 404)
    bad(api.post("/api/scene", json={"seed": "five"}), 422)
    bad(api.post("/api/scene", json={"seed": -1}), 422)
    bad(api.post("/api/scene", json={"seed": 1.5}), 422)
    bad(api.post("/api/scene", json={"distractors": 99}), 422)
    bad(api.post("/api/scene", json={"colour": "red"}), 422)
    bad(api.post("/api/scene/distractors", json={"n": True}), 422)
    bad(api.post("/api/scene", content=b"{not json", headers={"content-type": "application/json"}), 422)


def test_goal(api):
    assert api.get("/api/goal").json()["goal"] is None
    g = api.post("/api/goal", json={"mode": "auto"}).json()
    assert g["error_mm"] < 1.0 and g["inserted"] and g["mode"] == "auto" and len(g["p_goal"]) == 4
    assert api.get("/api/goal").json()["goal"]["p_goal"] == g["p_goal"]
    c = api.post("/api/goal", json={"mode": "current"}).json()       # the plug is still seated
    assert c["mode"] == "current" and c["error_mm"] < 2.0
    bad(api.post("/api/goal", json={"mode": "guess"}), 422)
    bad(api.post("/api/goal", json={"mode": 3}), 422)


def test_teleop(server, api):
    st = api.get("/api/state").json()
    p = st["tcp_pose"]
    tgt = {"x": p[0], "y": p[1], "z": p[2] + 0.05, "yaw": p[3], "speed": 0.1}
    r = api.post("/api/teleop/target", json=tgt).json()
    assert r["target"][2] == pytest.approx(p[2] + 0.05) and not r["clamped"]
    time.sleep(1.2)
    assert api.get("/api/state").json()["tcp_pose"][2] > p[2] + 0.03
    assert api.post("/api/teleop/stop").json()["tcp_pose"]
    s = api.post("/api/teleop/settings", json={"speed": 0.05, "limits": {"z": [0.0, 0.3]}}).json()
    assert s["speed"] == 0.05 and s["limits"]["z"] == [0.0, 0.3]
    bad(api.post("/api/teleop/settings", json={"limits": {"z": [0.3, 0.1]}}), 400)
    bad(api.post("/api/teleop/settings", json={"limits": {"z": [0.0, 5.0]}}), 400)
    bad(api.post("/api/teleop/target", json={**tgt, "x": 5.0}), 422)
    bad(api.post("/api/teleop/target", json={**tgt, "x": "far"}), 422)
    bad(api.post("/api/teleop/target", json={"x": 0.5}), 422)
    bad(api.post("/api/teleop/target", json={**tgt, "speed": 3.0}), 422)
    nan = json.dumps(tgt).replace(str(tgt["x"]), "NaN").encode()
    assert b"NaN" in nan
    bad(api.post("/api/teleop/target", content=nan, headers={"content-type": "application/json"}), 422)
    inf = json.dumps({**tgt, "z": 1e400}).encode()
    bad(api.post("/api/teleop/target", content=inf, headers={"content-type": "application/json"}), 422)
    # a jog: one step from where the arm rests (the jog buttons' and the keyboard box's command)
    rest = api.post("/api/teleop/target", json={**tgt, "z": p[2]}).json()["target"]
    base = None
    for _ in range(100):          # resting at its target: the jog base is that target
        base = api.get("/api/state").json()["jog_base"]
        if base == pytest.approx(rest, abs=1e-6):
            break
        time.sleep(0.2)
    assert base == pytest.approx(rest, abs=1e-6), "the arm did not come to rest at its target"
    j = api.post("/api/teleop/jog", json={"axis": "y", "direction": -1, "step_mm": 0.5}).json()
    assert j["target"] == pytest.approx([base[0], base[1] - 0.0005, *base[2:]], abs=1e-9)
    assert j["step_mm"] == 0.5 and api.get("/api/state").json()["jog_step_mm"] == 0.5
    assert api.post("/api/teleop/settings", json={"jog_step_mm": 5}).json()["jog_step_mm"] == 5.0
    bad(api.post("/api/teleop/settings", json={"jog_step_mm": 2}), 400)
    assert "step_mm must be one of 0.5, 1, 5" in bad(api.post("/api/teleop/jog", json={
        "axis": "x", "direction": 1, "step_mm": 3}), 400)
    bad(api.post("/api/teleop/jog", json={"axis": "w", "direction": 1}), 422)
    bad(api.post("/api/teleop/jog", json={"axis": "x", "direction": 0}), 422)
    # a browser client's name is not the API's to give: only a key the page was issued
    bad(api.post("/api/teleop/jog", json={"axis": "x", "direction": 1, "client": "web-0"}), 422)
    assert "unknown keyboard-box key" in bad(api.post("/api/teleop/jog", json={
        "axis": "x", "direction": 1, "key": "k" * 24}), 400)
    bad(api.post("/api/teleop/jog", json={"axis": "x", "direction": 1, "key": "short"}), 422)
    api.post("/api/teleop/stop")
    # the keyboard box's page: only the studio's own pages may frame it
    r = api.get("/teleop/keys", params={"key": "k" * 24})
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    assert "/api/teleop/jog" in r.text
    anc = r.headers["content-security-policy"].split("frame-ancestors", 1)[1].split(";")[0].split()
    ports = sorted({api.base_url.port, int(server.port)})
    assert sorted(anc) == sorted(f"{sch}://{h}:{p}" for p in ports for h in ("127.0.0.1", "localhost")
                                 for sch in ("http", "https")), anc
    bad(api.get("/teleop/keys", params={"key": "<script>alert(1)</script>"}), 422)
    assert api.get("/teleop/keys", headers={"Sec-Fetch-Site": "cross-site"}).status_code == 403


def test_recording(api):
    bad(api.post("/api/recording/stop"), 409)
    r = api.post("/api/recording/start", json={"dataset": "teleop-rec", "tags": ["demo"]}).json()
    assert r["active"] and r["dataset"] == "teleop-rec"
    bad(api.post("/api/recording/start", json={}), 409)
    g = api.get("/api/goal").json()["goal"]["p_goal"]
    api.post("/api/teleop/target", json={"x": g[0] + 0.004, "y": g[1], "z": g[2] + 0.02, "yaw": g[3]})
    time.sleep(1.5)
    assert api.get("/api/recording").json()["samples"] > 0
    out = api.post("/api/recording/stop").json()
    assert out["samples"] >= 10 and out["files"] and not out["active"]
    assert 12.0 <= out["rate_hz_sim"] <= 16.0
    bad(api.post("/api/recording/start", json={"dataset": "../../etc"}), 422)
    bad(api.post("/api/recording/start", json={"tags": [""]}), 422)


def test_sweep_job_progress_events_cancel(api):
    r = api.post("/api/jobs", json={"kind": "sweep", "params": {"samples": 45, "seed": 1}})
    assert r.status_code == 201
    jid = r.json()["id"]
    j = wait_job(api, jid, 90)
    assert j["state"] == "succeeded", j
    assert j["result"]["samples"] == 45 and j["progress"]["fraction"] == 1.0
    # the event stream of a finished job replays its events and ends
    with api.stream("GET", f"/api/jobs/{jid}/events") as s:
        assert s.headers["content-type"].startswith("text/event-stream")
        body = "".join(s.iter_text())
    events = [json.loads(line[6:]) for line in body.splitlines() if line.startswith("data: ")]
    assert [e["state"] for e in events if e["type"] == "state"] == ["queued", "running", "succeeded"]
    assert any(e["type"] == "progress" for e in events)
    assert len([e for e in events if e["seq"] > events[1]["seq"]]) < len(events)
    with api.stream("GET", f"/api/jobs/{jid}/events", params={"after": events[-2]["seq"]}) as s:
        tail = [ln for ln in s.iter_lines() if ln.startswith("data: ")]
    assert len(tail) == 1
    assert any(x["id"] == jid for x in api.get("/api/jobs").json())

    big = api.post("/api/jobs", json={"kind": "sweep", "params": {"samples": 50000}}).json()["id"]
    # The job starts in a child process and registers its goal first: on a loaded 2-core
    # machine the first sample can take well over 10 s.
    t0 = time.time()
    while api.get(f"/api/jobs/{big}").json()["progress"]["done"] == 0 and time.time() - t0 < 90:
        time.sleep(0.1)
    assert api.get(f"/api/jobs/{big}").json()["progress"]["done"] > 0, "the big sweep never started"
    assert api.post(f"/api/jobs/{big}/cancel").json()["id"] == big
    j = wait_job(api, big, 30)
    assert j["state"] == "cancelled" and 0 < j["result"]["samples"] < 50000

    bad(api.post("/api/jobs", json={"kind": "dance", "params": {}}), 422)
    bad(api.post("/api/jobs", json={"kind": "sweep", "params": {"samples": "many"}}), 400)
    bad(api.post("/api/jobs", json={"kind": "sweep", "params": {"samples": 0}}), 400)
    bad(api.post("/api/jobs", json={"kind": "sweep", "params": {"smaples": 10}}), 400)
    bad(api.post("/api/jobs", json={"kind": "sweep", "params": {"dataset": "../x"}}), 400)
    bad(api.post("/api/jobs", json={"kind": "train", "params": {"datasets": ["nope"]}}), 404)
    bad(api.post("/api/jobs", json={"kind": "eval", "params": {"checkpoint": "../../etc/passwd"}}), 400)
    bad(api.get("/api/jobs/0123456789ab"), 404)
    bad(api.post("/api/jobs/0123456789ab/cancel"), 404)
    bad(api.get("/api/jobs/0123456789ab/events"), 404)


def test_datasets(api):
    ds = {d["name"]: d for d in api.get("/api/datasets").json()}
    assert ds["rectangle"]["samples"] >= 45 and ds["teleop-rec"]["episodes"] == 1
    eps = api.get("/api/datasets/rectangle/episodes").json()
    e = eps[0]
    fr = api.get(f"/api/datasets/rectangle/episodes/{e['id']}/frames/2").json()
    assert fr["n"] == e["samples"] and len(fr["delta_p_mm_deg"]) == 4
    jpg = api.get(f"/api/datasets/rectangle/episodes/{e['id']}/frames/2/1.jpg")
    assert jpg.headers["content-type"] == "image/jpeg" and jpg.content[:2] == b"\xff\xd8"
    t = api.post(f"/api/datasets/rectangle/episodes/{e['id']}/tags", json={"add": ["good"]}).json()
    assert "good" in t["tags"]
    t = api.post(f"/api/datasets/rectangle/episodes/{e['id']}/tags", json={"add": ["bad"], "remove": ["good"]}).json()
    assert "bad" in t["tags"] and "good" not in t["tags"]
    # relabel against a new goal: the labels move, the files do not
    before = fr["delta_p"]
    # the arm is off the hole now: 'current' needs force to register an unseated goal
    assert api.post("/api/goal", json={"mode": "current", "force": True}).status_code == 200
    # that goal is centimetres from the recorded one (another placement): override says "I mean it"
    r = api.post("/api/datasets/rectangle/relabel", json={"episodes": [e["id"]], "override": True}).json()
    assert r["relabelled"] == [e["id"]]
    after = api.get(f"/api/datasets/rectangle/episodes/{e['id']}/frames/2").json()["delta_p"]
    assert after != before
    api.post("/api/datasets/rectangle/relabel", json={"episodes": [e["id"]], "clear": True})
    assert api.get(f"/api/datasets/rectangle/episodes/{e['id']}/frames/2").json()["delta_p"] == before
    # delete + undo
    assert api.post("/api/datasets/rectangle/delete", json={"episodes": [e["id"]]}).json()["deleted"] == [e["id"]]
    assert e["id"] not in {x["id"] for x in api.get("/api/datasets/rectangle/episodes").json()}
    bad(api.post("/api/datasets/rectangle/delete", json={"episodes": [e["id"]]}), 409)
    assert api.post("/api/datasets/rectangle/undo").json()["restored"] == [e["id"]]
    assert e["id"] in {x["id"] for x in api.get("/api/datasets/rectangle/episodes").json()}

    bad(api.get("/api/datasets/nope/episodes"), 404)
    bad(api.get("/api/datasets/..%2F..%2Fetc/episodes"), (404, 422))
    bad(api.get("/api/datasets/rectangle/episodes/deadbeef/frames/0"), 404)
    bad(api.get(f"/api/datasets/rectangle/episodes/{e['id']}/frames/99999"), 400)
    bad(api.get(f"/api/datasets/rectangle/episodes/{e['id']}/frames/0/2.jpg"), 422)
    bad(api.post(f"/api/datasets/rectangle/episodes/{e['id']}/tags", json={"add": [""]}), 422)
    bad(api.post("/api/datasets/rectangle/delete", json={"episodes": []}), 422)


def test_run_insert_and_telemetry(api):
    t0 = api.get("/api/telemetry").json()
    assert t0["live"]["delta_p_true"] is not None
    r = api.post("/api/run/insert", json={"controller": "c2f", "seed": 3, "speed": 0.0, "max_iters": 3}).json()
    assert r["status"] == "running"
    bad(api.post("/api/run/insert", json={"controller": "c2f"}), 409)
    for _ in range(240):
        run = api.get("/api/run").json()
        if run["status"] != "running":
            break
        time.sleep(0.25)
    assert run["status"] in ("success", "failure") and run["n_ticks"] >= 1
    tel = api.get("/api/telemetry").json()
    assert len(tel["delta_p_pred"]) == 4 and len(tel["delta_p_true"]) == 4
    assert tel["phase"] in (1, 2, 3) and len(tel["samples"]) == 4 and len(tel["spread"]) == 4
    # a long one can be stopped
    api.post("/api/run/insert", json={"controller": "oracle", "speed": 1.0})
    time.sleep(0.5)
    assert api.post("/api/run/stop").json()["status"] in ("stopping", "aborted", "success")
    for _ in range(40):
        if api.get("/api/run").json()["status"] != "running":
            break
        time.sleep(0.25)
    assert api.get("/api/run").json()["status"] in ("aborted", "success", "failure")
    bad(api.post("/api/run/insert", json={"controller": "magic"}), 422)
    bad(api.post("/api/run/insert", json={"speed": -1}), 422)


def test_policy_and_checkpoints(api):
    names = {c["name"] for c in api.get("/api/checkpoints").json()}
    assert "tiny" in names
    assert api.post("/api/policy", json={"checkpoint": "tiny"}).json()["state"] == "loading"
    bad(api.post("/api/policy", json={"checkpoint": "missing"}), 404)
    bad(api.post("/api/policy", json={"checkpoint": "../../etc/passwd"}), 422)


def test_train_eval_finetune_jobs(api):
    # tiny train on the datasets collected above
    r = api.post("/api/jobs", json={"kind": "train", "params": {"datasets": ["rectangle"], "steps": 2, "batch": 4,
                                                                "width": 8, "out": "t2"}}).json()
    j = wait_job(api, r["id"], 240)
    assert j["state"] == "succeeded", j
    assert j["result"]["checkpoint"] == "t2"
    r = api.post("/api/jobs", json={"kind": "eval", "params": {"controller": "oracle", "trials": 1}}).json()
    j = wait_job(api, r["id"], 120)
    assert j["state"] == "succeeded" and j["result"]["trials"] == 1, j
    assert "rollout_fraction" in bad(api.post("/api/jobs", json={"kind": "finetune", "params": {
        "wiggle_fraction": 0.5, "rollout_fraction": 0.6}}), 400)
    assert "rollout_rounds" in bad(api.post("/api/jobs", json={"kind": "finetune", "params": {
        "steps": 1, "rollout_rounds": 2}}), 400)
    r = api.post("/api/jobs", json={"kind": "finetune", "params": {
        "init": "tiny", "out": "ft", "sim_minutes": 0.05, "steps": 2, "batch": 4, "eval_trials": 1,
        "yaw_weight": 2.0, "load_after": False}}).json()
    j = wait_job(api, r["id"], 400)
    assert j["state"] == "succeeded", j
    res = j["result"]
    # a job collects in turn, in its own process (a daemonic one may not start another)
    assert not res["config"]["parallel_collect"] and "sweep_wait_s" not in res["stage_wall_s"]
    assert min(res["samples_by_kind"].values()) > 0
    assert res["before"]["trials"] == 1 and res["after"]["trials"] == 1
    assert res["config"]["yaw_weight"] == 2.0 and res["config"]["steps"] == 2
    assert res["config"]["rollout_rounds"] == 2 and res["samples_by_kind"]["rollout"] > 0
    assert set(res["stage_wall_s"]) >= {"register_s", "collect_s", "train_s", "eval_after_s"}
    assert "ft" in {c["name"] for c in api.get("/api/checkpoints").json()}


def test_control(api):
    assert api.post("/api/control/take").json()["driver"] == "api"
    assert api.get("/api/control").json()["driver"] == "api"
    assert api.post("/api/control/release").json()["driver"] is None


def test_fuzz_openapi_no_5xx(server, api):
    """Schemathesis: positive and negative cases for every operation, POST /api/jobs
    included (its jobs are cancelled after); no 5xx, and every status is one the schema lists."""
    import schemathesis
    from hypothesis import HealthCheck, given, settings
    from hypothesis.errors import Unsatisfiable
    from schemathesis.generation.modes import GenerationMode

    spec = api.get("/openapi.json").json()
    schema = schemathesis.openapi.from_url(server.api + "/openapi.json")
    # An insertion would hold the sim for its whole run; an event stream for its job's life.
    skip = {("POST", "/api/run/insert"), ("GET", "/api/jobs/{job_id}/events")}
    failures, undocumented, n_ops, calls = [], set(), 0, [0]
    for res in schema.get_all_operations():
        op = res.ok()
        if (op.method.upper(), op.path) in skip:
            continue
        n_ops += 1
        listed = {int(c) for c in spec["paths"][op.path][op.method.lower()]["responses"]} | {200, 201}
        for mode in (GenerationMode.POSITIVE, GenerationMode.NEGATIVE):
            @settings(max_examples=8, deadline=None, database=None, derandomize=True,
                      suppress_health_check=list(HealthCheck))
            @given(case=op.as_strategy(generation_mode=mode))
            def check(case):
                resp = case.call(base_url=server.api, timeout=60, headers={"X-Studio-Client": "fuzz"})
                calls[0] += 1
                if resp.status_code >= 500:
                    failures.append(f"{op.method} {op.path} {mode}: {resp.status_code} {resp.text[:200]}")
                elif resp.status_code not in listed:
                    undocumented.add(f"{op.method} {op.path}: {resp.status_code}")

            try:
                check()
            except Unsatisfiable:       # nothing to break in an operation without inputs
                assert mode == GenerationMode.NEGATIVE
    for j in api.get("/api/jobs").json():
        if j["state"] in ("queued", "running"):
            api.post(f"/api/jobs/{j['id']}/cancel")
    print(f"schemathesis: {calls[0]} requests over {n_ops} operations, {len(failures)} 5xx")
    assert n_ops >= 22 and calls[0] >= 8 * n_ops
    assert not failures, "\n".join(failures[:10])
    assert not undocumented, sorted(undocumented)
    assert api.get("/api/health").json()["ok"]


def test_token_required_off_loopback(tmp_path):
    """Bound to 0.0.0.0: the API and the page (through its token gate) want the token."""
    import asyncio

    import viser
    import websockets

    s = StudioServer(tmp_path, host="0.0.0.0", env={"STUDIO_TOKEN": "s3cret-token"})
    try:
        s.wait(headers={"Authorization": "Bearer s3cret-token"})
        with httpx.Client(base_url=s.api, timeout=10) as c:
            assert c.get("/api/health").status_code == 401
            assert c.get("/api/health", headers={"Authorization": "Bearer wrong"}).status_code == 401
            assert c.get("/api/health", headers={"Authorization": "Bearer s3cret-token"}).status_code == 200
            assert c.get("/api/health", params={"token": "s3cret-token"}).status_code == 200
            assert "token" in c.get("/openapi.json").json()["detail"]
        with httpx.Client(base_url=s.page, timeout=10) as c:
            assert c.get("/").status_code == 401
            r = c.get("/", params={"token": "s3cret-token"})
            assert r.status_code == 302 and "studio_session=" in r.headers["set-cookie"]
            # the cookie holds a session id, never the token itself
            sid = r.headers["set-cookie"].split("studio_session=", 1)[1].split(";", 1)[0]
            assert len(sid) >= 24 and "s3cret-token" not in r.headers["set-cookie"]
            assert "<html" in c.get("/", headers={"Cookie": f"studio_session={sid}"}).text.lower()
            assert c.get("/", headers={"Cookie": "studio_token=s3cret-token"}).status_code == 401
            assert c.get("/", headers={"Cookie": "studio_session=made-up"}).status_code == 401
        # the page's session also opens the API (its keyboard box is an iframe on the API port)
        with httpx.Client(base_url=s.api, timeout=10) as c:
            assert c.get("/api/health", headers={"Cookie": f"studio_session={sid}"}).status_code == 200
            assert c.get("/api/health", headers={"Cookie": "studio_session=made-up"}).status_code == 401
            # the cookie goes to every port of the host: a page on another port is still refused
            foreign = {"Cookie": f"studio_session={sid}", "Origin": "http://127.0.0.1:1",
                       "Content-Type": "application/json"}
            assert c.post("/api/teleop/stop", headers=foreign, content=b"{}").status_code == 403
            keys = c.get("/teleop/keys", headers={"Cookie": f"studio_session={sid}"})
            assert keys.status_code == 200
            # any Host is accepted here, so the box may be framed by the page of this host only
            csp = keys.headers["content-security-policy"]
            assert f"http://127.0.0.1:{s.port}" in csp and "*" not in csp.split("frame-ancestors", 1)[1]

        async def ws(port, cookie, extra=None):
            hdr = {"Cookie": f"studio_session={cookie}", **(extra or {})}
            async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"],
                                          additional_headers=hdr, max_size=2**27) as w:
                return len(await asyncio.wait_for(w.recv(), 20))

        assert asyncio.run(ws(s.port, sid)) > 16
        with pytest.raises(Exception):
            asyncio.run(ws(s.port, "wrong"))
        # a foreign page's websocket is refused even with a session
        with pytest.raises(Exception):
            asyncio.run(ws(s.port, sid, {"Origin": "http://evil.example"}))
        # the inner (loopback) viser port answers only the gate: not even a local user gets in
        inner = [int(p) for p in _listening_ports(s.proc.pid) if p not in (s.port, s.api_port)]
        assert inner, "the inner viser port was not found"
        for port in inner:
            assert httpx.get(f"http://127.0.0.1:{port}/", timeout=5).status_code == 403
            with pytest.raises(Exception):
                asyncio.run(ws(port, sid))
            with pytest.raises(Exception):      # a client-sent secret header is not the secret
                asyncio.run(ws(port, sid, {"X-Studio-Proxy": "guess"}))
    finally:
        s.stop()


def _listening_ports(pid: int) -> list[int]:
    """TCP ports a process listens on (from /proc: its socket inodes against /proc/net/tcp*)."""
    import os

    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            t = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if t.startswith("socket:["):
            inodes.add(t[8:-1])
    ports = []
    for f in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(f).read_text().splitlines()[1:]
        except OSError:
            continue
        for ln in lines:
            parts = ln.split()
            if parts[3] == "0A" and parts[9] in inodes:        # 0A: LISTEN
                ports.append(int(parts[1].rsplit(":", 1)[1], 16))
    return ports
