"""The studio's eval and sweep jobs on several workers (issue 14): over the REST API of a
real `studio serve`, each job in its real child process, its units on real Ray actors.

Ray starts once for the module (as in tests/test_scale.py): the studio is served with
$STUDIO_RAY_ADDRESS pointing at that cluster, so a job of 2 workers runs its units on 2
actors of it (deterministic: without an address the job's own process is one of the
workers and, on a loaded 2-core machine, often finishes a short job before its local
cluster is up). The eval's trials depend only on (seed, object, trial), so 1 and 2 workers
must give the same per-object rows and trial summaries; a sweep of 2 workers must end with
the samples asked for across its episode files, also when cancelled and resumed; bad
`workers` values are refused before anything is queued."""
from __future__ import annotations

import json
import os
import re
import time
from pathlib import Path

import pytest

from studio.jobs.tasks import RAY_ADDRESS_ENV, sweep_units, tagged_samples
from tools.studio_server import StudioServer, tiny_checkpoint, wait_job


@pytest.fixture(scope="module")
def ray_address():
    """A 2-CPU local Ray cluster for this module; yields its address."""
    import ray

    from data.workers import cluster

    with cluster(2) as info:
        assert info["local"] and info["cpus"] == 2
        yield ray.get_runtime_context().gcs_address


@pytest.fixture(scope="module")
def server(tmp_path_factory, ray_address):
    tmp = tmp_path_factory.mktemp("job_workers")
    s = StudioServer(tmp, checkpoint=tiny_checkpoint(tmp / "tiny.safetensors"), headless=True,
                     env={RAY_ADDRESS_ENV: ray_address}).wait()
    yield s
    s.stop()


@pytest.fixture(scope="module")
def api(server):
    with server.client() as c:
        yield c


def _ray_titles() -> set[str]:
    """The titles of Ray's processes now (an actor running a unit is ``ray::_Host.run``)."""
    out = set()
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            title = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")[0].decode(errors="replace")
        except OSError:
            continue
        if title.startswith("ray::"):
            out.add(title)
    return out


def _submit(api, kind: str, params: dict) -> str:
    r = api.post("/api/jobs", json={"kind": kind, "params": params})
    assert r.status_code == 201, r.text
    return r.json()["id"]


def _watch(api, job_id: str, until=None, timeout: float = 300.0) -> set[str]:
    """Poll a job until it ends or until(job) is true; the Ray process titles seen meanwhile.
    The timeout is generous: on 2 cores shared with a training these jobs took over 120 s
    once (a slow job is not what these tests check; a stuck one still fails)."""
    seen: set[str] = set()
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        j = api.get(f"/api/jobs/{job_id}").json()
        if j["state"] not in ("queued", "running") or (until is not None and until(j, seen)):
            return seen
        seen |= _ray_titles()
        time.sleep(0.1)
    raise TimeoutError(f"job {job_id} still running after {timeout} s")


def test_eval_job_on_two_workers_matches_one(api):
    """The policy path: the checkpoint by name, each actor loading it itself (the direct
    controller: one policy call per trial, so the sampler's noise shows in every record)."""
    params = {"controller": "direct", "checkpoint": "tiny", "trials": 3, "seed": 4, "objects": ["rectangle", "type-c"]}
    one = wait_job(api, _submit(api, "eval", params), 300)
    jid = _submit(api, "eval", {**params, "workers": 2})
    seen = _watch(api, jid)
    two = wait_job(api, jid, 10)
    assert one["state"] == "succeeded" and two["state"] == "succeeded", (one["error"], two["error"])
    # with an address every unit runs on an actor (map_units): they were there
    assert any(t.startswith("ray::_Host") for t in seen), f"no Ray actor during the job: {sorted(seen)}"
    assert one["params"]["workers"] == 1 and two["params"]["workers"] == 2
    a, b = one["result"], two["result"]
    assert a["trials"] == b["trials"] == 6
    assert a["objects"] == b["objects"] and a["trial_summaries"] == b["trial_summaries"]
    assert [t["object"] for t in b["trial_summaries"]] == ["rectangle"] * 3 + ["type-c"] * 3
    assert two["progress"]["done"] == two["progress"]["total"] == 6


def test_sweep_job_on_two_workers_cancel_and_resume(api, server):
    """Cancelled while the actor collects, then resumed: the samples asked for end up in the
    job's tagged episode files, and each unit's files carry its own seed."""
    assert api.post("/api/goal", json={"mode": "auto"}).status_code == 200
    total = 600
    jid = _submit(api, "sweep", {"samples": total, "seed": 7, "workers": 2, "dataset": "w2"})
    _watch(api, jid, until=lambda j, seen: j["progress"]["done"] >= 60)
    assert api.post(f"/api/jobs/{jid}/cancel").status_code == 200
    j = wait_job(api, jid, 60)
    assert j["state"] == "cancelled", j
    res = j["result"]
    out_dir = Path(server.data_dir) / "datasets" / "w2"
    tag = f"studio-job-{jid}"
    on_disk, _ = tagged_samples(out_dir, "rectangle", tag)
    assert 0 < res["samples"] == on_disk < total and res["workers"] == 2
    assert [u["seed"] for u in res["units"]] == [u[2] for u in sweep_units(total, 7, 2)]

    r = api.post(f"/api/jobs/{jid}/resume")
    assert r.status_code == 201, r.text
    j2 = wait_job(api, r.json()["id"], 120)
    assert j2["state"] == "succeeded", j2
    res2 = j2["result"]
    assert res2["samples"] == total and res2["resumed_from"] == on_disk
    assert tagged_samples(out_dir, "rectangle", tag)[0] == total
    # the resumed part: two units that each collected their share, under their own seeds
    assert [(u["samples"], u["seed"]) for u in res2["units"]] == [
        (n, seed) for _, n, seed in sweep_units(total - on_disk, 7 + on_disk, 2)]
    seeds = {re.match(r"rectangle_sweep_s(\d+)_", f.name).group(1) for f in out_dir.glob("rectangle_sweep_s*.mcap")}
    assert {str(u["seed"]) for u in res2["units"]} <= seeds


@pytest.mark.parametrize("kind,workers,why", [("eval", 0, "greater than or equal to 1"),
                                              ("sweep", 0, "greater than or equal to 1"),
                                              ("eval", 9, "less than or equal to 8"),
                                              ("sweep", "2", "valid integer"),
                                              ("eval", 1.5, "valid integer")])
def test_bad_workers_refused(api, kind, workers, why):
    before = len(api.get("/api/jobs").json())
    r = api.post("/api/jobs", json={"kind": kind, "params": {"workers": workers}})
    assert r.status_code == 400, r.text
    detail = r.json()["detail"]
    assert f"{kind}.workers" in json.dumps(detail) and why in json.dumps(detail), detail
    assert len(api.get("/api/jobs").json()) == before


def test_bad_ray_address_of_the_studio_named(monkeypatch):
    """$STUDIO_RAY_ADDRESS is the studio's setting: a bad one is refused at submit, naming it
    (and ignored by one-worker jobs, which never use Ray)."""
    from studio.errors import BadRequest
    from studio.jobs.specs import _check_workers

    monkeypatch.setenv(RAY_ADDRESS_ENV, "not an address")
    with pytest.raises(BadRequest, match=rf"eval.workers: \${RAY_ADDRESS_ENV} of the studio: --ray-address must be"):
        _check_workers("eval", 2)
    _check_workers("eval", 1)


def _ray_daemons_under(root_pid: int) -> set[int]:
    """PIDs of Ray's own daemons (gcs_server, raylet) that descend from `root_pid`."""
    parent, names = {}, {}
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            stat = Path(f"/proc/{pid}/stat").read_text()
            exe = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")[0].decode(errors="replace")
        except OSError:
            continue
        parent[int(pid)] = int(stat.rsplit(")", 1)[1].split()[1])
        names[int(pid)] = Path(exe).name
    out = set()
    for pid, name in names.items():
        if name not in ("gcs_server", "raylet"):
            continue
        p = pid
        while p > 1 and p != root_pid:
            p = parent.get(p, 1)
        if p == root_pid:
            out.add(pid)
    return out


def test_a_job_without_an_address_brings_up_its_own_cluster_and_takes_it_down(tmp_path):
    """Without $STUDIO_RAY_ADDRESS a 2-worker sweep job starts a local Ray cluster of its
    own (in the job's child process, beside the unit it runs itself), ends with every
    sample asked for, and leaves no Ray daemon behind when it ends."""
    s = StudioServer(tmp_path, headless=True).wait()
    try:
        with s.client() as api:
            assert api.post("/api/goal", json={"mode": "auto"}).status_code == 200
            jid = _submit(api, "sweep", {"samples": 400, "seed": 3, "workers": 2, "dataset": "own"})
            seen: set[int] = set()
            end = time.monotonic() + 300
            while api.get(f"/api/jobs/{jid}").json()["state"] in ("queued", "running") and time.monotonic() < end:
                seen |= _ray_daemons_under(s.proc.pid)
                time.sleep(0.2)
            j = wait_job(api, jid, 10)
            assert j["state"] == "succeeded", j["error"]
            assert j["result"]["samples"] == 400 and j["result"]["workers"] == 2
            assert tagged_samples(Path(s.data_dir) / "datasets" / "own", "rectangle", f"studio-job-{jid}")[0] == 400
            assert seen, "the job never started a Ray cluster of its own"
            deadline = time.monotonic() + 20
            while (left := seen & _ray_daemons_under(s.proc.pid)) and time.monotonic() < deadline:
                time.sleep(0.5)
            assert not left, f"Ray daemons {sorted(left)} outlived the job"
    finally:
        s.stop()
