"""A screenshot of a rollout recording in rerun's own web viewer (the one bundled in rerun-sdk),
served on loopback and opened in headless Chromium:

    MUJOCO_GL=egl .venv/bin/python tools/rerun_screenshot.py            # records one trial first
    .venv/bin/python tools/rerun_screenshot.py --rrd DATA_DIR/rollouts/NAME.rrd

Without ``--rrd`` it records one trial the way the project does (``studio eval --objects usb-3
--trials 1 --seed 0 --rrd OUT.rrd``, c2f with the shipped ``checkpoints/generalist.safetensors``).
It then serves the file with ``rerun --serve-web`` on free loopback ports, with rerun's
analytics switched off in a private config dir (rerun 0.47 has no environment variable that
turns them off: it follows ``analytics.json``, which ``rerun analytics disable`` writes, so a
fresh ``XDG_CONFIG_HOME`` holding one that says ``"analytics_enabled": false`` is used; the
served page then carries ``<meta name="rerun-analytics" content="off">``). The browser is
Playwright's Chromium via ``launch_chromium`` (swiftshader WebGL2, ``renderer=webgl``) and
every request that does not go to 127.0.0.1 is aborted, so nothing leaves the machine (the
page asks for Google fonts and rerun's examples manifest; both are refused and listed).

Readiness is read from the viewer itself: ``WebHandle.viewer_state()`` (the viewer-control
``GetStateResponse``) is polled until nothing is loading, the recording's ``sim_time`` range
is the trial's, every entity of the file is in the viewer (``GetRecordingSchema``) and the
viewer's views are those of the blueprint the file carries (`data.rerun_export.blueprint_views`:
the 3D world, Δx Δy Δz Δψ, phase, both wrist views, the summary), unchanged over three frames.
Any report a view carries (rerun's red (!) warnings, e.g. "2D visualizers require a pinhole
ancestor") fails the run. The time cursor is then put on the trial's last fine-phase iteration
(viewer-control ``SetTimeCursor``) and the page is saved as
``docs/screenshots/rerun_rollout_viewer.png``. The rerun server is stopped at the end,
whatever happened.

The viewer-control messages are encoded here by hand (a few protobuf fields); their field
numbers are rerun 0.47's ``rerun/v1alpha1/viewer_control.proto`` (read from the descriptor
embedded in the ``rerun`` binary). Nothing is clicked: the layout is the recording's blueprint.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
import urllib.parse
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from tools.studio_server import free_ports, launch_chromium  # noqa: E402

RERUN = str(Path(sys.executable).with_name("rerun"))
OUT_PNG = ROOT / "docs" / "screenshots" / "rerun_rollout_viewer.png"
VIEWPORT = {"width": 1440, "height": 900}

# ---------------------------------------------------------------- analytics off, privately


def analytics_off_env(home: Path) -> dict:
    """Environment for a rerun process whose analytics config (a private one under ``home``)
    says disabled; checked with ``rerun analytics config`` before it is used."""
    cfg, data = home / "config", home / "data"
    (cfg / "rerun").mkdir(parents=True, exist_ok=True)
    (cfg / "rerun" / "analytics.json").write_text(json.dumps({
        "analytics_enabled": False, "analytics_id": "0" * 32, "metadata": {},
        "config_file_path": str(cfg / "rerun" / "analytics.json"),
        "data_dir_path": str(data / "rerun" / "analytics")}))
    env = dict(os.environ, XDG_CONFIG_HOME=str(cfg), XDG_DATA_HOME=str(data), XDG_CACHE_HOME=str(home / "cache"))
    p = subprocess.run([RERUN, "analytics", "config"], env=env, capture_output=True, text=True, timeout=60)
    try:
        enabled = json.loads(p.stdout)["analytics_enabled"]
    except (ValueError, KeyError) as e:
        raise RuntimeError(f"`rerun analytics config` did not answer: {p.stdout[-500:]} {p.stderr[-500:]}") from e
    if enabled is not False:
        raise RuntimeError(f"rerun analytics are not off with {cfg}: {p.stdout}")
    return env


# ---------------------------------------------------------------- the bundled web viewer


class WebViewer:
    """``rerun --serve-web`` for one .rrd on 127.0.0.1 (free ports: ``web`` for the viewer's
    HTTP, ``grpc`` for the relay the page reads the recording from)."""

    def __init__(self, rrd: Path, home: Path, timeout: float = 60.0):
        self.rrd = Path(rrd)
        self.web, self.grpc = free_ports(2)
        self.log_path = home / "rerun_serve_web.log"
        env = analytics_off_env(home)
        self._log = open(self.log_path, "wb")
        self.proc = subprocess.Popen(
            [RERUN, "--serve-web", "--bind", "127.0.0.1", "--web-viewer-port", str(self.web),
             "--port", str(self.grpc), str(self.rrd)],
            env=env, stdout=self._log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
            start_new_session=True)
        try:
            self._wait(timeout)
        except BaseException:
            self.stop()
            raise

    @property
    def base(self) -> str:
        return f"http://127.0.0.1:{self.web}"

    def page_url(self, renderer: str = "webgl") -> str:
        src = f"rerun+http://127.0.0.1:{self.grpc}/relay"
        return f"{self.base}/?url={urllib.parse.quote(src, safe='')}&renderer={renderer}&persist=0&hide_welcome_screen"

    def get(self, path: str, timeout: float = 30.0):
        with urllib.request.urlopen(self.base + path, timeout=timeout) as r:
            return r.status, dict(r.headers), r.read()

    def _wait(self, timeout: float) -> None:
        end = time.monotonic() + timeout
        while True:
            if self.proc.poll() is not None:
                raise RuntimeError(f"rerun --serve-web exited ({self.proc.returncode}): {self.log()[-2000:]}")
            try:
                status, _, body = self.get("/", timeout=5)
                if status == 200 and b"re_viewer.js" in body:
                    return
            except OSError:
                pass
            if time.monotonic() > end:
                raise RuntimeError(f"rerun's web viewer did not answer on {self.base}: {self.log()[-2000:]}")
            time.sleep(0.2)

    def log(self) -> str:
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors="replace")

    def _group_alive(self) -> bool:
        try:
            os.killpg(self.proc.pid, 0)
        except ProcessLookupError:
            return False
        return True

    def stop(self) -> None:
        """SIGTERM to the process group (``.venv/bin/rerun`` is a Python wrapper that runs the
        real binary as a child: waiting for the wrapper alone leaves the binary, and its
        listening ports, behind for a moment), then wait until the whole group is gone."""
        if self._group_alive():
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signal.SIGTERM)
            end = time.monotonic() + 10
            while self._group_alive() and time.monotonic() < end:
                self.proc.poll()
                time.sleep(0.05)
            if self._group_alive():
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(self.proc.pid, signal.SIGKILL)
        self.proc.wait(timeout=10)
        end = time.monotonic() + 10
        while self._group_alive() and time.monotonic() < end:  # the orphaned binary, until reaped
            time.sleep(0.05)
        if not self._log.closed:
            self._log.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()


# ---------------------------------------------------------------- viewer control (protobuf by hand)


def _varint(n: int) -> bytes:
    n &= (1 << 64) - 1
    out = bytearray()
    while True:
        b, n = n & 0x7F, n >> 7
        out.append(b | 0x80 if n else b)
        if not n:
            return bytes(out)


def pb(num: int, value) -> bytes:
    """One protobuf field: bool / int as a varint, str / bytes (a message) length-delimited."""
    if isinstance(value, (bool, int)):
        return _varint(num << 3) + _varint(int(value))
    value = value.encode() if isinstance(value, str) else bytes(value)
    return _varint((num << 3) | 2) + _varint(len(value)) + value


def unpb(buf: bytes) -> dict[int, list]:
    """Field number -> values (ints for varints, bytes for length-delimited ones)."""
    from data.episode.format import read_varint

    out: dict[int, list] = {}
    i = 0
    while i < len(buf):
        key, i = read_varint(buf, i)
        num, wt = key >> 3, key & 7
        if wt == 0:
            v, i = read_varint(buf, i)
            v = v - (1 << 64) if v >= 1 << 63 else v
        elif wt == 2:
            n, i = read_varint(buf, i)
            v, i = bytes(buf[i:i + n]), i + n
        elif wt in (1, 5):
            n = 8 if wt == 1 else 4
            v, i = bytes(buf[i:i + n]), i + n
        else:
            raise ValueError(f"protobuf wire type {wt}")
        out.setdefault(num, []).append(v)
    return out


def _s(d: dict, k: int, default: str = "") -> str:
    return d[k][0].decode() if k in d else default


def viewer_state(page) -> dict:
    """``WebHandle.viewer_state()`` decoded: loading sources, recordings with their timelines
    (name -> (start, end, current)), views (class, name, origin, visible, reports)."""
    st = unpb(bytes(page.evaluate("() => Array.from(window._handle.viewer_state())")))
    recs = []
    for r in st.get(3, []):
        r = unpb(r)
        tls = {}
        for t in r.get(2, []):
            t = unpb(t)
            rng = unpb(t[3][0]) if 3 in t else {}
            cur = unpb(t[4][0]).get(1, [None])[0] if 4 in t else None
            tls[_s(unpb(t[1][0]), 1)] = (rng.get(1, [0])[0] if rng else None, rng.get(2, [0])[0] if rng else None, cur)
        recs.append({"store_id": _s(r, 1), "timelines": tls})
    views = []
    for v in st.get(5, []):
        v = unpb(v)
        views.append({"class": _s(v, 2), "name": _s(v, 3), "origin": _s(v, 4), "visible": bool(v.get(5, [0])[0]),
                      "reports": [_s(unpb(x), 2) for x in v.get(6, [])]})
    return {"location": _s(st, 1), "active": _s(st, 2), "recordings": recs, "views": views,
            "loading": [_s(unpb(x), 2) or _s(unpb(x), 1) for x in st.get(7, [])], "version": _s(st, 6)}


def viewer_control(page, request: bytes) -> dict[int, list]:
    """One ``ViewerControlRequest`` through ``WebHandle.viewer_control`` (answers after the
    viewer's next frame), its ``ViewerControlResponse`` decoded."""
    ans = page.evaluate("async (b) => Array.from(await window._handle.viewer_control(new Uint8Array(b)))",
                        list(request))
    return unpb(bytes(ans))


def set_time_cursor(page, timeline: str, t_ns: int) -> int:
    # ViewerControlRequest.set_time_cursor = 6: SetTimeCursorRequest{timeline = 2: Timeline{name = 1},
    # time = 3: TimelineTime{time = 1}, play_state = 5: PAUSED = 1}
    ans = viewer_control(page, pb(6, pb(2, pb(1, timeline)) + pb(3, pb(1, t_ns)) + pb(5, 1)))
    return unpb(unpb(ans[6][0])[4][0])[1][0]  # SetTimeCursorResponse.time = 4 .time = 1


# ---------------------------------------------------------------- the recording


def make_recording(out: Path, *, checkpoint: str, controller: str, obj: str, seed: int) -> Path:
    cmd = [sys.executable, "-m", "studio.cli", "eval", "--checkpoint", checkpoint, "--controller", controller,
           "--objects", obj, "--trials", "1", "--seed", str(seed), "--rrd", str(out)]
    print("recording:", " ".join(cmd[2:]), file=sys.stderr)
    p = subprocess.run(cmd, cwd=ROOT, env=dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl")),
                       capture_output=True, text=True, timeout=900)
    if p.returncode != 0:
        raise RuntimeError(f"studio eval failed: {p.stderr[-2000:]}")
    return out


def trial_ticks(rrd: Path) -> tuple[str, list[tuple[int, int]], set[str]]:
    """The first trial's entity path, its (sim_time ns, phase) per iteration, and every entity
    path under it, read back with rerun's own reader."""
    from rerun.chunk import RrdReader

    trial, ticks, paths = None, [], set()
    for ch in RrdReader(rrd).store().stream():
        path = ch.entity_path
        paths.add(path)
        if trial is None and path.startswith("/trials/") and path.endswith("/phase") and not ch.is_static:
            rb = ch.to_record_batch()
            ts = [int(t.total_seconds() * 1e9 + 0.5) for t in rb.column("sim_time").to_pylist()]
            ph = [int(v[0]) for v in rb.column("Scalars:scalars").to_pylist()]
            trial, ticks = path.removesuffix("/phase"), sorted(zip(ts, ph))
    if trial is None:
        raise RuntimeError(f"{rrd}: no /trials/*/phase entity (not a rollout recording)")
    return trial, ticks, {q for q in paths if q.startswith(trial + "/")}


# ---------------------------------------------------------------- the screenshot

def viewer_entities(page) -> set[str]:
    # get_recording_schema = 7: GetRecordingSchemaRequest{max_entities = 3}
    # -> GetRecordingSchemaResponse{entities = 2: RecordingEntitySchema{entity_path = 1}}
    ans = unpb(viewer_control(page, pb(7, pb(3, 10_000)))[7][0])
    return {_s(unpb(e), 1) for e in ans.get(2, [])}


def _wait_ready(page, ticks: list, entities: set[str], views: list[dict], timeout: float) -> dict:
    """Until the viewer holds every entity of the trial, its sim_time range is the trial's, its
    views are the file's blueprint views (class, name, origin), and all that is unchanged over
    three frames (each poll goes through `viewer_control`, which answers after the viewer's next
    frame: a slow software-rendered frame cannot pass for a stable state)."""
    want = sorted((v["class"], v["name"], "/" + v["origin"].strip("/")) for v in views)
    t_range = (ticks[0][0], ticks[-1][0])
    end = time.monotonic() + timeout
    last, stable, st, missing, got = None, 0, None, None, None
    while time.monotonic() < end:
        if page.evaluate("() => window._handle.has_panicked()"):
            msg = page.evaluate("() => window._handle.panic_message()")
            raise RuntimeError(f"rerun web viewer panicked: {msg}")
        viewer_control(page, pb(3, b""))  # wait for a frame
        st = viewer_state(page)
        missing = sorted(entities - viewer_entities(page))
        got = sorted((v["class"], v["name"], "/" + v["origin"].strip("/")) for v in st["views"])
        ranges = [r["timelines"].get("sim_time", (None, None, None))[:2] for r in st["recordings"]]
        ok = not st["loading"] and not missing and t_range in ranges and got == want
        key = json.dumps([st["views"], ranges], sort_keys=True)
        stable = stable + 1 if ok and key == last else 0
        last = key
        if stable >= 3:
            return st
        time.sleep(0.5)
    raise TimeoutError(f"the viewer did not show the blueprint's views {want} within {timeout:.0f} s; "
                       f"it shows {got}; missing entities {missing}; last state: {st}")


def screenshot(rrd: Path, out: Path, *, time_s: float | None = None, timeout: float = 240.0) -> dict:
    from playwright.sync_api import sync_playwright

    from data.rerun_export import blueprint_views

    trial, ticks, entities = trial_ticks(rrd)
    views = blueprint_views(rrd)
    if not views:
        raise RuntimeError(f"{rrd} carries no blueprint (recorded before data/rerun_export.py sent one?)")
    if time_s is None:  # the last fine-phase iteration (phase 2), else the middle one
        fine = [t for t, ph in ticks if ph == 2]
        t_ns = fine[-1] if fine else ticks[len(ticks) // 2][0]
    else:
        t_ns = int(round(time_s * 1e9))
    info: dict = {"rrd": str(rrd), "trial": trial, "iterations": len(ticks), "sim_time_s": t_ns / 1e9}
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="rerun_shot_") as home, WebViewer(rrd, Path(home)) as srv:
        _, _, html = srv.get("/")
        info["analytics_meta_off"] = b'<meta name="rerun-analytics" content="off"' in html
        blocked: list[str] = []
        console: list[str] = []

        def route(r):
            u = r.request.url
            if u.startswith(("http://127.0.0.1:", "data:", "blob:")):
                r.continue_()
            else:
                blocked.append(u)
                r.abort()

        with sync_playwright() as p:
            browser = launch_chromium(p)
            try:
                page = browser.new_page(viewport=VIEWPORT)
                page.on("console", lambda m: console.append(f"{m.type}: {m.text[:300]}")
                        if m.type in ("error", "warning") else None)
                page.route("**/*", route)
                page.goto(srv.page_url())
                try:
                    page.wait_for_function("() => !!window._handle", timeout=timeout * 1000, polling=500)
                except Exception as e:
                    text = page.evaluate("() => document.getElementById('center_text')?.innerText || ''")
                    raise RuntimeError(f"the viewer did not start: {text!r}; console: {console[-15:]}") from e
                info["started_s"] = round(time.monotonic() - t0, 1)
                st = _wait_ready(page, ticks, entities, views, timeout)
                info["loaded_s"] = round(time.monotonic() - t0, 1)
                info["viewer_version"] = st["version"]
                info["views"] = [f"{v['class']} {v['origin']} {v['name']!r}" for v in st["views"]]
                reports = {f"{v['class']} {v['origin']}": sorted(set(v["reports"])) for v in st["views"] if v["reports"]}
                if reports:
                    page.screenshot(path=str(out.with_name(out.stem + "_failed.png")), timeout=180_000)
                    raise RuntimeError(f"views report problems (rerun's red (!)): {reports}")
                got = set_time_cursor(page, "sim_time", t_ns)
                if got != t_ns:
                    raise RuntimeError(f"time cursor at {got} ns, asked {t_ns}")
                page.mouse.move(1060, 17)  # a blank spot of the top bar: no hover line or highlight
                for _ in range(3):
                    viewer_control(page, pb(3, b""))
                st = viewer_state(page)
                reports = {f"{v['class']} {v['origin']}": sorted(set(v["reports"])) for v in st["views"] if v["reports"]}
                if reports:
                    raise RuntimeError(f"views report problems at the time cursor: {reports}")
                info["interacted_s"] = round(time.monotonic() - t0, 1)
                out.parent.mkdir(parents=True, exist_ok=True)
                page.screenshot(path=str(out), timeout=180_000)
                info["png"] = str(out)
            finally:
                browser.close()
        info["blocked_requests"] = blocked
        info["console_errors"] = [c for c in console if c.startswith("error")]
    info["total_s"] = round(time.monotonic() - t0, 1)
    return info


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rrd", type=Path, help="an existing rollout recording (default: record one trial)")
    ap.add_argument("--checkpoint", default="checkpoints/generalist.safetensors")
    ap.add_argument("--controller", default="c2f", choices=["c2f", "direct", "oracle"])
    ap.add_argument("--object", default="usb-3")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--time-s", type=float, help="sim_time to show (default: the last fine-phase iteration)")
    ap.add_argument("--out", type=Path, default=OUT_PNG)
    ap.add_argument("--timeout", type=float, default=240.0, help="s for the viewer to start / to load")
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="rerun_rec_") as tmp:
        rrd = a.rrd or make_recording(Path(tmp) / "rollout.rrd", checkpoint=a.checkpoint, controller=a.controller,
                                      obj=a.object, seed=a.seed)
        info = screenshot(rrd, a.out, time_s=a.time_s, timeout=a.timeout)
    print(json.dumps(info, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
