"""Faults the studio must survive (docs/RELIABILITY.md), each against the real parts: a real
`studio serve` (or StudioApp behind a real uvicorn), real signals, real child processes, a
real size-limited file system.

- stopping the server (SIGTERM / SIGINT / SIGHUP, and SIGKILL) stops its job's child; the
  job reads 'interrupted' after a restart and can be re-run; a partial episode is
  recovered at start;
- `studio collect` finishes its episode on SIGTERM; `studio dataset recover` repairs one a
  SIGKILL left;
- a cancelled train job never overwrites a finished checkpoint; default outputs never
  collide;
- /api/health reports a stalled sim thread, its clock never runs back;
- the disk filling up while recording: a clear error, the sim keeps running, earlier
  episodes intact;
- 10,000 random teleop targets: no joint-limit, velocity or workspace violation;
- 200 websocket reconnects: no growth in threads or file descriptors.
"""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import pytest

from tools.studio_server import STUDIO, StudioServer, free_port, wait_job

H = {"X-Studio-Client": "tests"}


def _client(s: StudioServer) -> httpx.Client:
    return httpx.Client(base_url=s.api, timeout=60.0, headers=H)


def _children(pid: int) -> list[int]:
    out = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True).stdout.split()
    return [int(x) for x in out]


def _job_children(pid: int) -> list[int]:
    """The job's worker process among the server's children (not multiprocessing's
    resource tracker)."""
    kids = []
    for k in _children(pid):
        try:
            cmd = Path(f"/proc/{k}/cmdline").read_bytes()
        except OSError:
            continue
        if b"resource_tracker" not in cmd:
            kids.append(k)
    return kids


def _alive(pid: int) -> bool:
    try:
        st = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return st.rsplit(")", 1)[1].split()[0] != "Z"


def _start_sweep(c: httpx.Client, samples: int = 20000) -> str:
    assert c.post("/api/goal", json={"mode": "auto"}).status_code == 200
    r = c.post("/api/jobs", json={"kind": "sweep", "params": {"samples": samples}})
    assert r.status_code == 201, r.text
    jid = r.json()["id"]
    t0 = time.time()
    while time.time() - t0 < 90:
        j = c.get(f"/api/jobs/{jid}").json()
        if j["progress"]["done"] > 0:
            return jid
        time.sleep(0.2)
    raise AssertionError(f"the sweep never started: {j}")


# --------------------------------------------------------------------- stops
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT, signal.SIGHUP])
def test_stop_signal_ends_the_job_child_and_the_job_is_interrupted(tmp_path, sig):
    s = StudioServer(tmp_path, headless=True).wait()
    try:
        with _client(s) as c:
            jid = _start_sweep(c)
            assert _job_children(s.proc.pid), "no job child process"
            kids = _children(s.proc.pid)        # with multiprocessing's resource tracker
            t0 = time.monotonic()
            s.proc.send_signal(sig)
            s.proc.wait(20)
            stop_s = time.monotonic() - t0
        time.sleep(0.5)
        # not even a zombie: a clean stop reaps its children (PID 1 of a container may not)
        assert not [k for k in kids if Path(f"/proc/{k}").exists()], "a child outlived the server"
        assert s.proc.returncode == 0, s.log()
        assert stop_s < 8.0, f"stopping took {stop_s:.1f} s"
        rec = json.loads((s.data_dir / "jobs" / jid / "job.json").read_text())
        assert rec["state"] == "interrupted" and 0 < rec["progress"]["done"] < 20000
        assert not list((s.data_dir / "datasets").rglob("*.partial")), "the episode was left unfinished"
    finally:
        s.stop()
    if sig != signal.SIGTERM:       # the restart is the same after any stop: once is enough
        return
    # after a restart the job is listed as interrupted and runs again on request
    s2 = _restart(tmp_path)
    try:
        with _client(s2) as c:
            j = c.get(f"/api/jobs/{jid}").json()
            assert j["state"] == "interrupted" and "rerun" in j["error"]
            r = c.post(f"/api/jobs/{jid}/rerun")
            assert r.status_code == 201 and r.json()["params"]["samples"] == 20000, r.text
            assert c.get(f"/api/jobs/{r.json()['id']}").json()["rerun_of"] == jid
            c.post(f"/api/jobs/{r.json()['id']}/cancel")
    finally:
        s2.stop()


def _restart(tmp: Path) -> StudioServer:
    """A new `studio serve` on the same data folder (tmp/studio-data)."""
    return StudioServer(tmp, headless=True).wait()


PR_SET_CHILD_SUBREAPER = 36


class _Reaper:
    """This test process as a subreaper (what systemd, `docker run --init` or tini are to a
    real studio): the orphans of a SIGKILLed server are reparented here instead of to a
    PID 1 that may never reap them, so the test can see each one exit and reap it.
    Only the pids it is given are waited for (never -1: that would steal other tests'
    children)."""

    def __enter__(self):
        import ctypes

        self._libc = ctypes.CDLL(None, use_errno=True)
        if self._libc.prctl(PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0) != 0:
            pytest.skip("prctl(PR_SET_CHILD_SUBREAPER) is not available")
        self._pids, self._reaped = set(), set()
        return self

    def reap(self, pids, timeout: float) -> dict[int, tuple[int, float]]:
        """{pid: (exit code, seconds until it exited)}; waits up to timeout for all."""
        t0, out = time.monotonic(), {}
        self._pids |= set(pids)
        while len(out) < len(pids) and time.monotonic() - t0 < timeout:
            for k in pids:
                if k in out:
                    continue
                try:
                    got, status = os.waitpid(k, os.WNOHANG)
                except ChildProcessError:       # not (yet) reparented to us
                    continue
                if got == k:
                    out[k] = (os.waitstatus_to_exitcode(status), time.monotonic() - t0)
                    self._reaped.add(k)
            time.sleep(0.05)
        return out

    def __exit__(self, *exc):
        for k in self._pids - self._reaped:      # a failed test leaves nothing running
            try:
                os.kill(k, signal.SIGKILL)
                os.waitpid(k, 0)
            except (ProcessLookupError, ChildProcessError):
                pass
        self._libc.prctl(PR_SET_CHILD_SUBREAPER, 0, 0, 0, 0)


@pytest.mark.parametrize("way", ["pdeathsig", "watchdog"])
def test_sigkill_of_the_server_ends_its_job_child_which_closes_its_episode(tmp_path, way):
    """After a SIGKILL of `studio serve` its job child notices (the kernel's parent-death
    signal; with that switched off, the child's getppid() watchdog), closes its episode and
    exits 0 within the grace; multiprocessing's resource tracker exits too. Nothing runs on,
    and under a reaping parent nothing stays a zombie."""
    from studio.jobs.child import CHILD_GRACE_S, NO_PDEATHSIG_ENV

    env = {NO_PDEATHSIG_ENV: "1"} if way == "watchdog" else {}
    with _Reaper() as reaper:
        s = StudioServer(tmp_path, headless=True, env=env).wait()
        try:
            with _client(s) as c:
                jid = _start_sweep(c)
                job_kids = _job_children(s.proc.pid)
                kids = _children(s.proc.pid)          # with the resource tracker
                assert job_kids and len(kids) > len(job_kids), kids
                s.proc.kill()
                s.proc.wait(10)
                done = reaper.reap(kids, CHILD_GRACE_S + 5)
                print(f"{way}: exit code, s after the SIGKILL: {done}")
        finally:
            s.stop()
        assert set(done) == set(kids), f"still running after the server's SIGKILL: {set(kids) - set(done)}"
        for k in job_kids:
            code, t = done[k]
            # 0: it saw the parent go, cancelled itself and returned (not the grace's SIGALRM)
            assert code == 0 and t < CHILD_GRACE_S, (way, code, t)
        assert not [k for k in kids if Path(f"/proc/{k}").exists()], "a zombie is left"
    assert not list((s.data_dir / "datasets").rglob("*.partial")), "the child did not close its episode"
    rec = json.loads((s.data_dir / "jobs" / jid / "job.json").read_text())
    assert rec["state"] == "running"          # what the killed server last wrote; a start reads it interrupted


def test_sigkill_orphans_nothing_and_the_partial_episode_is_recovered(tmp_path):
    """SIGKILL of the server: its child follows (parent-death signal). SIGKILL of both: the
    open episode stays `.partial`, and the next start recovers it into the dataset."""
    s = StudioServer(tmp_path, headless=True).wait()
    try:
        with _client(s) as c:
            jid = _start_sweep(c)
            kids = _job_children(s.proc.pid)
            s.proc.kill()
            s.proc.wait(10)
            t0 = time.monotonic()
            while [k for k in kids if _alive(k)] and time.monotonic() - t0 < 10:
                time.sleep(0.1)
            assert not [k for k in kids if _alive(k)], "the job's child outlived a SIGKILLed server"
    finally:
        s.stop()
    s2 = _restart(tmp_path)
    try:
        with _client(s2) as c:
            assert c.get(f"/api/jobs/{jid}").json()["state"] == "interrupted"
            before = {d["name"]: d["samples"] for d in c.get("/api/datasets").json()}["rectangle"]
            jid2 = _start_sweep(c)
            while c.get(f"/api/jobs/{jid2}").json()["progress"]["done"] < 40:
                time.sleep(0.2)
            kids = _job_children(s2.proc.pid)
            for k in kids:                   # both at once: no one closes the episode
                os.kill(k, signal.SIGKILL)
            s2.proc.kill()
            s2.proc.wait(10)
    finally:
        s2.stop()
    parts = list((s.data_dir / "datasets").rglob("*.mcap.partial"))
    assert parts, "expected a partial episode after SIGKILL of server and child"
    s3 = _restart(tmp_path)
    try:
        with _client(s3) as c:
            after = {d["name"]: d["samples"] for d in c.get("/api/datasets").json()}["rectangle"]
            assert c.get(f"/api/jobs/{jid2}").json()["state"] == "interrupted"
        assert "recovered" in s3.log()
        assert not list((s.data_dir / "datasets").rglob("*.mcap.partial"))
        assert after > before + 10, (before, after)
    finally:
        s3.stop()


def test_collect_sigterm_finishes_the_episode_and_recover_cli(tmp_path):
    out = tmp_path / "ds"
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    cmd = [STUDIO, "collect", "sweep", "--object", "rectangle", "--samples", "100000", "--out", str(out)]

    def run_until_writing():
        p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
        t0 = time.time()
        while time.time() - t0 < 90:
            parts = list(out.glob("*.mcap.partial"))
            if parts and parts[0].stat().st_size > 50_000:
                return p
            time.sleep(0.2)
        p.kill()
        raise AssertionError("collect never wrote")

    p = run_until_writing()
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=30)
    assert p.returncode == 0, err.decode()[-2000:]
    assert not list(out.glob("*.partial")), "SIGTERM left a partial episode"
    from data.episode import EpisodeReader

    files = sorted(out.glob("*.mcap"))
    with EpisodeReader(files[0]) as r:
        assert len(r) > 0

    p = run_until_writing()
    p.kill()
    p.wait()
    assert list(out.glob("*.mcap.partial"))
    r = subprocess.run([STUDIO, "dataset", "recover", str(out)], capture_output=True, text=True, env=env, timeout=60)
    assert r.returncode == 0, r.stderr
    rep = json.loads(r.stdout.strip().splitlines()[-1])
    assert rep["recovered"] == 1 and rep["samples_kept"] > 0
    assert not list(out.glob("*.partial"))
    bad = subprocess.run([STUDIO, "dataset", "recover", str(tmp_path / "nope")], capture_output=True, text=True,
                         env=env, timeout=60)
    assert bad.returncode != 0 and "does not exist" in bad.stderr and "Traceback" not in bad.stderr


# ---------------------------------------------------------------- outputs
def test_train_outputs_never_overwrite_a_finished_checkpoint(tmp_path):
    from tools.studio_server import tiny_checkpoint

    s = StudioServer(tmp_path, headless=True, checkpoint=tiny_checkpoint(tmp_path / "tiny.safetensors")).wait()
    try:
        with _client(s) as c:
            jid = _start_sweep(c, samples=30)
            assert wait_job(c, jid, 120)["state"] == "succeeded"
            small = {"datasets": ["rectangle"], "steps": 2, "batch": 4, "width": 8}
            a = c.post("/api/jobs", json={"kind": "train", "params": small}).json()
            b = c.post("/api/jobs", json={"kind": "train", "params": small}).json()
            # two default outputs never collide (the first is reserved while its job is active)
            assert (a["params"]["out"], b["params"]["out"]) == ("rectangle-train", "rectangle-train-2")
            c.post(f"/api/jobs/{b['id']}/cancel")
            a = wait_job(c, a["id"], 240)
            assert a["state"] == "succeeded" and a["result"]["checkpoint"] == "rectangle-train", a
            nxt = c.post("/api/jobs", json={"kind": "train", "params": small}).json()
            assert nxt["params"]["out"] == "rectangle-train-2"      # the finished one is taken
            c.post(f"/api/jobs/{nxt['id']}/cancel")
            wait_job(c, nxt["id"], 60)
            ck = s.data_dir / "checkpoints" / "rectangle-train.safetensors"
            digest = ck.read_bytes()
            # an explicit out that exists: refused unless asked
            r = c.post("/api/jobs", json={"kind": "train", "params": {**small, "out": "rectangle-train"}})
            assert r.status_code == 409 and "overwrite" in r.json()["detail"]
            for name in ("generalist", "tiny"):
                r = c.post("/api/jobs", json={"kind": "train", "params": {**small, "out": name, "overwrite": True}})
                assert r.status_code == 409, r.text
            # asked to overwrite, then cancelled: the finished checkpoint stays as it was
            long = {**small, "steps": 100000, "out": "rectangle-train", "overwrite": True}
            jid = c.post("/api/jobs", json={"kind": "train", "params": long}).json()["id"]
            t0 = time.time()
            while c.get(f"/api/jobs/{jid}").json()["progress"]["done"] < 3 and time.time() - t0 < 120:
                time.sleep(0.2)
            c.post(f"/api/jobs/{jid}/cancel")
            j = wait_job(c, jid, 60)
            assert j["state"] == "cancelled", j
            assert j["result"]["checkpoint"] is None and j["result"]["partial_checkpoint"].startswith(str(s.data_dir))
            assert ck.read_bytes() == digest, "a cancelled job overwrote a finished checkpoint"
    finally:
        s.stop()


# ------------------------------------------------------------------ health
class _Blocker:
    """A listener whose on_workcell blocks the sim thread until released."""

    def __init__(self):
        self.release = threading.Event()

    def on_workcell(self, app, wc):
        self.release.wait(30)


def _inprocess(tmp_path, **cfg):
    import uvicorn

    from studio.api import create_api
    from studio.app import StudioApp, StudioConfig
    from studio.security import OriginPolicy

    app = StudioApp(StudioConfig(data_dir=str(tmp_path / "d"), render=False, **cfg)).start()
    port = free_port()
    server = uvicorn.Server(uvicorn.Config(create_api(app, policy=OriginPolicy.for_bind("127.0.0.1", [port], False)),
                                           host="127.0.0.1", port=port, log_level="warning"))
    th = threading.Thread(target=server.run, daemon=True)
    th.start()
    t0 = time.time()
    while not server.started and time.time() - t0 < 20:
        time.sleep(0.05)

    def stop():
        server.should_exit = True
        th.join(10)
        app.stop()

    return app, f"http://127.0.0.1:{port}", stop


def test_health_reports_a_stalled_sim_thread_and_a_monotonic_clock(tmp_path, monkeypatch):
    import studio.api

    monkeypatch.setattr(studio.api, "SIM_STALL_S", 1.0)
    app, url, stop = _inprocess(tmp_path)
    try:
        with httpx.Client(base_url=url, timeout=10, headers=H) as c:
            h0 = c.get("/api/health")
            assert h0.status_code == 200 and h0.json()["ok"] and h0.json()["sim_heartbeat_age_s"] < 1.0
            time.sleep(0.5)
            assert c.post("/api/scene", json={"seed": 5}).status_code == 200
            h1 = c.get("/api/health").json()
            assert h1["t_sim"] < h0.json()["t_sim"] + 0.5          # a new scene starts its clock at 0 ...
            assert h1["t_sim_total"] > h0.json()["t_sim_total"]    # ... the studio's clock goes on
            assert h1["sim_ticks"] > h0.json()["sim_ticks"]
            blocker = _Blocker()
            threading.Thread(target=lambda: app.call("attach", listener=blocker, timeout=60), daemon=True).start()
            time.sleep(2.0)
            h2 = c.get("/api/health")
            assert h2.status_code == 503 and h2.json()["ok"] is False and h2.json()["sim_heartbeat_age_s"] > 1.0
            blocker.release.set()
            time.sleep(0.5)
            assert c.get("/api/health").json()["ok"]
    finally:
        stop()


# ---------------------------------------------------------------- disk full
@pytest.fixture
def small_fs(tmp_path):
    """A 1 MB tmpfs (needs permission to mount; skipped where there is none)."""
    mnt = tmp_path / "small"
    mnt.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1024k", "tmpfs", str(mnt)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a size-limited tmpfs here: {r.stderr.strip()}")
    yield mnt
    subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def test_disk_full_while_recording(tmp_path, small_fs):
    s = StudioServer(tmp_path, headless=True, extra=["--data-dir", str(small_fs)]).wait()
    try:
        with _client(s) as c:
            assert c.post("/api/goal", json={"mode": "auto"}).status_code == 200
            g = c.get("/api/goal").json()["goal"]["p_goal"]

            def wiggle(k):
                c.post("/api/teleop/target", json={"x": g[0] + 0.004 * (-1) ** k, "y": g[1], "z": g[2] + 0.02,
                                                   "yaw": g[3]})

            assert c.post("/api/recording/start", json={"dataset": "first"}).status_code == 200
            for k in range(3):
                wiggle(k)
                time.sleep(0.4)
            first = c.post("/api/recording/stop").json()
            assert first["samples"] > 5 and not first.get("error")
            assert c.post("/api/recording/start", json={"dataset": "second"}).status_code == 200
            t0, rec = time.time(), {}
            while time.time() - t0 < 90:
                wiggle(int(time.time()))
                rec = c.get("/api/recording").json()
                if not rec["active"]:
                    break
                time.sleep(0.3)
            assert not rec["active"] and "No space left" in rec.get("error", ""), rec
            h = c.get("/api/health").json()
            assert h["ok"], "the sim thread must survive a full disk"
            # the studio still answers commands
            assert c.post("/api/teleop/target", json={"x": g[0], "y": g[1], "z": g[2] + 0.05, "yaw": g[3]}).status_code == 200
            assert c.post("/api/recording/stop").status_code == 409
    finally:
        s.stop()
    from data.episode import EpisodeReader

    files = sorted((small_fs / "datasets" / "first").glob("*.mcap"))
    assert len(files) == 1
    with EpisodeReader(files[0]) as r:
        assert len(r) == first["samples"] and r.image(len(r) - 1, 0).shape[2] == 3


# ----------------------------------------------------------------- teleop
PANDA_QD_MAX = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])   # rad/s, Franka datasheet


class _Watch:
    """On the sim thread, every published frame: joint positions against the model's
    ranges, joint speeds against the Panda's limits, the TCP against the workspace."""

    def __init__(self, limits: dict, tol_m: float = 0.01):
        self.limits, self.tol = limits, tol_m
        self.frames = 0
        self.violations: list[str] = []
        self.max_qd = 0.0

    def on_frame(self, app, wc, images):
        from sim.panda import Q_LOWER, Q_UPPER

        self.frames += 1
        q = wc.data.qpos[:7]
        qd = np.abs(wc.data.qvel[:7])
        self.max_qd = max(self.max_qd, float((qd / PANDA_QD_MAX).max()))
        if (q < Q_LOWER - 1e-3).any() or (q > Q_UPPER + 1e-3).any():
            self.violations.append(f"joint limit: q={np.round(q, 3).tolist()}")
        if (qd > PANDA_QD_MAX).any():
            self.violations.append(f"joint speed: {np.round(qd, 2).tolist()} rad/s")
        p = wc.tcp_pose()
        for i, k in enumerate("xyz"):
            lo, hi = self.limits[k]
            if not lo - self.tol <= p[i] <= hi + self.tol:
                self.violations.append(f"workspace: tcp {k}={p[i]:.4f}")
        if len(self.violations) > 50:
            del self.violations[20:]


def test_10000_random_teleop_targets(tmp_path):
    from concurrent.futures import ThreadPoolExecutor

    from studio.app import DEFAULT_LIMITS, MAX_TELEOP_SPEED

    app, url, stop = _inprocess(tmp_path)
    watch = _Watch(DEFAULT_LIMITS)
    app.add_listener(watch)
    rng = np.random.default_rng(0)
    lim = np.array([DEFAULT_LIMITS[k] for k in ("x", "y", "z", "yaw")])
    bodies = []
    for i in range(10_000):
        kind = i % 5
        p = rng.uniform(lim[:, 0], lim[:, 1])
        if kind == 1:                              # exactly at the limits
            p = np.where(rng.random(4) < 0.5, lim[:, 0], lim[:, 1])
        b = {"x": p[0], "y": p[1], "z": p[2], "yaw": p[3], "speed": float(rng.uniform(0.001, MAX_TELEOP_SPEED))}
        if kind == 2:                              # far outside
            b[["x", "y", "z", "yaw"][i % 4]] = float(rng.choice([-1, 1]) * 10 ** rng.uniform(0, 300))
        if kind == 3:                              # huge / bad speeds
            b["speed"] = float(rng.choice([1e9, 1e300, -1.0, 0.0, 0.151]))
        bodies.append(b)
    bodies[4] = {"x": "NaN"}
    codes = {}
    t0 = time.monotonic()
    port = int(url.rsplit(":", 1)[1])

    def send(chunk):
        """HTTP/1.1 pipelining on one keep-alive connection, 50 requests per batch: the
        client spends little CPU, so the server and the sim get the cores."""
        out = []
        with socket.create_connection(("127.0.0.1", port), timeout=30) as sk:
            f = sk.makefile("rb")
            for i in range(0, len(chunk), 50):
                reqs = []
                for b in chunk[i:i + 50]:
                    body = b'{"x": NaN, "y": 0, "z": 0.1}' if b.get("x") == "NaN" else json.dumps(b).encode()
                    reqs.append(b"POST /api/teleop/target HTTP/1.1\r\nHost: 127.0.0.1\r\n"
                                b"Content-Type: application/json\r\nContent-Length: %d\r\n\r\n%s" % (len(body), body))
                sk.sendall(b"".join(reqs))
                for _ in reqs:
                    status = int(f.readline().split()[1])
                    n = 0
                    while (line := f.readline()) not in (b"\r\n", b""):
                        if line.lower().startswith(b"content-length:"):
                            n = int(line.split(b":")[1])
                    f.read(n)
                    out.append(status)
        return out

    try:
        with ThreadPoolExecutor(4) as ex:
            for res in ex.map(send, [bodies[i::4] for i in range(4)]):
                for code in res:
                    codes[code] = codes.get(code, 0) + 1
        wall = time.monotonic() - t0
        # the arm still answers: a last target inside is reached
        with httpx.Client(base_url=url, timeout=30, headers=H) as c:
            goal = [0.55, 0.0, 0.2, 0.0]
            c.post("/api/teleop/target", json={"x": goal[0], "y": goal[1], "z": goal[2], "yaw": goal[3], "speed": 0.15})
            t1 = time.time()
            while time.time() - t1 < 15:
                p = c.get("/api/state").json()["tcp_pose"]
                if np.linalg.norm(np.subtract(p[:3], goal[:3])) < 0.005:
                    break
                time.sleep(0.2)
            assert np.linalg.norm(np.subtract(p[:3], goal[:3])) < 0.005, p
            assert c.get("/api/health").json()["ok"]
    finally:
        stop()
    print(f"10,000 targets in {wall:.1f} s: {codes}; frames watched {watch.frames}, "
          f"max joint speed {watch.max_qd:.2f} of the limit; violations {len(watch.violations)}")
    assert not [c for c in codes if c >= 500], codes
    assert set(codes) <= {200, 422}, codes
    assert codes.get(200, 0) > 4000 and codes.get(422, 0) > 3000
    assert watch.frames > 100
    assert not watch.violations, watch.violations[:5]
    assert wall < 60, f"{wall:.0f} s"


# ---------------------------------------------------------------- reconnects
def _proc_counts(pid: int) -> tuple[int, int, int]:
    """(threads, open fds, RSS kB) of a process."""
    st = Path(f"/proc/{pid}/status").read_text()
    rss = int(next(ln for ln in st.splitlines() if ln.startswith("VmRSS")).split()[1])
    return len(os.listdir(f"/proc/{pid}/task")), len(os.listdir(f"/proc/{pid}/fd")), rss


def test_200_websocket_reconnects_leak_nothing(tmp_path):
    """200 viser clients connect, get the scene and close. Nothing of theirs may stay: no
    thread, no file descriptor, no client state held by a reference cycle (viser's handler
    kept each client's connection, tasks and message windows in one until a rare full
    collection: about 110 kB of RSS per reconnect, docs/RELIABILITY.md), and no live memory
    a full collection and ``malloc_trim(0)`` do not give back. The server's memory report
    (`studio.malloc.memory_report`) comes on SIGUSR1 with $STUDIO_MEMORY_DUMP set."""
    import asyncio

    import viser
    import websockets

    dump = tmp_path / "memory.jsonl"
    s = StudioServer(tmp_path, env={"STUDIO_MEMORY_DUMP": str(dump)}).wait()

    try:
        async def connect(n):
            for _ in range(n):
                async with websockets.connect(f"ws://127.0.0.1:{s.port}", subprotocols=[f"viser-v{viser.__version__}"],
                                              max_size=2**27) as w:
                    await asyncio.wait_for(w.recv(), 20)

        asyncio.run(connect(20))               # warm-up: caches, thread pools
        time.sleep(2.0)
        t0, f0, m0 = _proc_counts(s.proc.pid)
        r0 = s.memory_report(dump)            # collects the warm-up's garbage, trims
        asyncio.run(connect(200))
        time.sleep(3.0)                        # let viser run its disconnect callbacks
        t1, f1, m1 = _proc_counts(s.proc.pid)
        r1 = s.memory_report(dump)
        live = r1["rss_kb_after_malloc_trim"] - r0["rss_kb_after_malloc_trim"]
        print(f"200 reconnects: threads {t0} -> {t1}, fds {f0} -> {f1}, RSS {m0} -> {m1} kB; "
              f"unreachable {r1['gc_unreachable']} {r1['garbage_types']} frames {r1['garbage_frames']}; "
              f"after gc + malloc_trim {r0['rss_kb_after_malloc_trim']} -> {r1['rss_kb_after_malloc_trim']} kB")
        assert t1 <= t0 + 2 and f1 <= f0 + 5, (t0, t1, f0, f1)
        # Frames among the cycles: before the fix, 2 or more per client that outlived the
        # young collections (viser's handler, producers, consumer; websockets' keepalive)
        # and with them the message windows; now none.
        assert sum(r1["garbage_frames"].values()) <= 10, r1["garbage_frames"]
        # What gc + malloc_trim cannot give back: measured -1.6 MB over 200
        assert live < 200 * 25, f"live memory grew {live / 1024:.1f} MB over 200 reconnects"
        # Plain RSS: a gross bound only (the first report trimmed the heap in between);
        # `bench/bench_soak.py --reconnects` measures it, 4 kB per reconnect (docs/RELIABILITY.md)
        assert m1 - m0 < 200 * 100, f"RSS grew {(m1 - m0) / 1024:.0f} MB over 200 reconnects"
        with httpx.Client(base_url=s.api, timeout=10) as c:
            assert c.get("/api/health").json()["ok"]
    finally:
        s.stop()


# ----------------------------------------------------------------- resume
def _datasets(c: httpx.Client) -> dict[str, int]:
    return {d["name"]: d["samples"] for d in c.get("/api/datasets").json()}


def _kill_all(s: StudioServer, reaper: _Reaper) -> None:
    """SIGKILL the job child and the server together (nobody closes the open episode)."""
    kids = _children(s.proc.pid)
    for k in _job_children(s.proc.pid):
        os.kill(k, signal.SIGKILL)
    s.proc.kill()
    s.proc.wait(10)
    reaper.reap(kids, 10)


def test_an_interrupted_sweep_resumes_into_the_same_dataset(tmp_path):
    """Server and child SIGKILLed mid-sweep: after the restart the job is listed as
    interrupted, its partial episode is recovered (the dataset counts it), and
    POST /resume collects only what is missing into the same dataset, in the job's own
    scene (not the one the studio shows now)."""
    from data.episode import EpisodeReader

    n = 200
    with _Reaper() as reaper:
        s = StudioServer(tmp_path, headless=True).wait()
        try:
            with _client(s) as c:
                jid = _start_sweep(c, samples=n)
                while c.get(f"/api/jobs/{jid}").json()["progress"]["done"] < 40:
                    time.sleep(0.1)
                _kill_all(s, reaper)
        finally:
            s.stop()
    assert list((s.data_dir / "datasets" / "rectangle").glob("*.mcap.partial"))
    s2 = _restart(tmp_path)
    try:
        with _client(s2) as c:
            assert jid in [j["id"] for j in c.get("/api/jobs").json()]
            j = c.get(f"/api/jobs/{jid}").json()
            assert j["state"] == "interrupted" and "resume" in j["error"], j
            before = _datasets(c)["rectangle"]
            assert 20 < before < n, before                  # the recovered partial counts
            assert c.post("/api/scene", json={"seed": 7}).status_code == 200   # another scene now
            r = c.post(f"/api/jobs/{jid}/resume")
            assert r.status_code == 201, r.text
            j2 = wait_job(c, r.json()["id"], 120)
            assert j2["state"] == "succeeded" and j2["resume_of"] == jid, j2
            assert j2["result"]["resumed_from"] == before and j2["result"]["samples"] == n, j2["result"]
            assert _datasets(c)["rectangle"] == n
            # resumed once already; a finished job; an unknown one
            assert c.post(f"/api/jobs/{jid}/resume").status_code == 409
            assert c.post(f"/api/jobs/{j2['id']}/resume").status_code == 409
            assert c.post("/api/jobs/0123456789ab/resume").status_code == 404
    finally:
        s2.stop()
    files = sorted((s.data_dir / "datasets" / "rectangle").glob("*.mcap"))
    assert len(files) >= 2
    goals, tags = set(), set()
    for f in files:
        with EpisodeReader(f) as r:
            goals.add(tuple(np.round(r.p_goal_file, 9)))
            tags.add(tuple(r.meta.tags))
    assert len(goals) == 1, "the resumed part was collected in another scene"
    assert tags == {("studio-sweep", f"studio-job-{jid}")}, tags


def test_an_interrupted_training_resumes_from_its_last_saved_step(tmp_path):
    """A training stopped by a SIGKILL of the server saves its state at the cancel its
    child gives itself; POST /resume continues from that step and the checkpoint lands
    under the job's name. A kind that cannot resume is refused with a pointer to /rerun."""
    from tools.studio_server import tiny_checkpoint

    ck = tiny_checkpoint(tmp_path / "tiny.safetensors")
    steps = 30          # progress is reported every 10 steps; the resumed part runs the rest
    train = {"datasets": ["rectangle"], "steps": steps, "batch": 4, "width": 8}
    with _Reaper() as reaper:
        s = StudioServer(tmp_path, headless=True, checkpoint=ck).wait()
        try:
            with _client(s) as c:
                assert wait_job(c, _start_sweep(c, samples=30), 120)["state"] == "succeeded"
                jid = c.post("/api/jobs", json={"kind": "train", "params": train}).json()["id"]
                while c.get(f"/api/jobs/{jid}").json()["progress"]["done"] < 10:
                    time.sleep(0.1)
                ev = c.post("/api/jobs", json={"kind": "eval", "params": {"trials": 1, "controller": "oracle"}})
                kids = _children(s.proc.pid)
                s.proc.kill()
                s.proc.wait(10)
                reaper.reap(kids, 10)
        finally:
            s.stop()
    s2 = StudioServer(tmp_path, headless=True, checkpoint=ck).wait()
    try:
        with _client(s2) as c:
            assert c.get(f"/api/jobs/{jid}").json()["state"] == "interrupted"
            r = c.post(f"/api/jobs/{ev.json()['id']}/resume")       # queued behind the training
            assert r.status_code == 409 and "rerun" in r.json()["detail"], r.text
            r = c.post(f"/api/jobs/{jid}/resume")
            assert r.status_code == 201, r.text
            j2 = wait_job(c, r.json()["id"], 180)
            res = j2["result"]
            assert j2["state"] == "succeeded" and res["resumed"] and res["checkpoint"] == "rectangle-train", j2
            assert 10 <= res["start_step"] < steps and res["steps"] == steps, res
            assert res["steps_run"] == steps - res["start_step"], res
            assert (s2.data_dir / "checkpoints" / "rectangle-train.safetensors").is_file()
    finally:
        s2.stop()
