"""Helpers that drive a real studio (tests, screenshots, benchmarks): a tiny policy checkpoint and a real `studio serve`
subprocess on free ports (shared per test module)."""
from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STUDIO = str(Path(sys.executable).with_name("studio"))

CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--use-gl=swiftshader", "--enable-unsafe-swiftshader",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--no-first-run"]
# /usr/bin/chromium without CAP_SYS_NICE (see the script): run as root, its browser and GPU
# processes otherwise renice themselves to -8 and starve the studio they are testing.
CHROMIUM = str(ROOT / "tools" / "chromium-unprivileged") if shutil.which("setpriv") else "/usr/bin/chromium"


def launch_chromium(playwright, **kw):
    """Headless Chromium (Playwright's sync API) as every test, bench and screenshot tool
    runs it: Debian's build, software WebGL, no priority of its own."""
    return playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, **kw)


def free_port() -> int:
    """A loopback port free a moment ago. Another process may take it before it is bound:
    where the server can take a socket, prefer `bound_socket`."""
    s = bound_socket()
    p = s.getsockname()[1]
    s.close()
    return p


def free_ports(n: int) -> list[int]:
    """n distinct loopback ports free a moment ago (all bound at once, so no two are equal;
    two `free_port()` calls in a row may return the same number)."""
    socks = [bound_socket() for _ in range(n)]
    try:
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def bound_socket() -> socket.socket:
    """A socket bound to a fresh loopback port and kept: hand it to the server (uvicorn's
    `Server.run(sockets=[...])`) so no other bind can take the port in between, and while it
    is held `free_port` cannot return the same number."""
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    return s


def tiny_checkpoint(path: Path) -> Path:
    """An untrained, very small diffusion policy with Δp normalisation set (seconds to make);
    its cameras differ from the workcell's defaults, so the studio must rebuild for it."""
    import numpy as np
    import torch

    from policy.checkpoint import save_checkpoint
    from policy.model import DeltaPolicy, PolicyConfig, compute_delta_stats

    torch.manual_seed(0)
    pol = DeltaPolicy(PolicyConfig(width=8, cond_dim=32, hidden=32, n_blocks=1, time_dim=16, n_samples=4,
                                   ddim_steps=2, image_size=96, cam_fovy_deg=50.0, cam_offsamples=2))
    rng = np.random.default_rng(0)
    pol.set_normalization(compute_delta_stats(rng.uniform([-0.08, -0.08, -0.12, -0.7], [0.08, 0.08, 0.0, 0.7],
                                                          size=(256, 4))))
    return save_checkpoint(path, pol)


#: `StudioServer(extra=NO_SHADOWS)`: pages without shadow maps. Software WebGL renders the
#: lights' shadow maps every frame at their own size, so even a shrunk 3-D view pays for them;
#: the browser tests that do not look at shadows start the studio this way.
NO_SHADOWS = ["--no-shadows"]


class StudioServer:
    """`studio serve` in a subprocess; `api` / `page` are base URLs."""

    def __init__(self, tmp: Path, *, checkpoint: Path | None = None, headless: bool = False,
                 host: str = "127.0.0.1", env: dict | None = None, extra: list[str] | None = None):
        self.port, self.api_port = free_ports(2)
        self.tmp = Path(tmp)
        self.data_dir = self.tmp / "studio-data"
        self.log_path = self.tmp / f"serve-{self.api_port}.log"
        cmd = [STUDIO, "serve", "--host", host, "--port", str(self.port), "--api-port", str(self.api_port),
               "--data-dir", str(self.data_dir)]
        if checkpoint is not None:
            cmd += ["--checkpoint", str(checkpoint)]
        if headless:
            cmd.append("--headless")
        cmd += extra or []
        e = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"), **(env or {}))
        self._log = open(self.log_path, "w")
        self.proc = subprocess.Popen(cmd, stdout=self._log, stderr=subprocess.STDOUT, cwd=ROOT, env=e)
        self.api = f"http://127.0.0.1:{self.api_port}"
        self.page = f"http://127.0.0.1:{self.port}/"

    def wait(self, timeout: float = 60.0, headers: dict | None = None) -> StudioServer:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if self.proc.poll() is not None:
                raise RuntimeError(f"studio serve exited ({self.proc.returncode}):\n{self.log()}")
            try:
                req = urllib.request.Request(self.api + "/api/health", headers=headers or {})
                with urllib.request.urlopen(req, timeout=2) as r:
                    if r.status == 200:
                        return self
            except OSError:
                time.sleep(0.3)
        raise TimeoutError(f"no /api/health within {timeout} s:\n{self.log()}")

    def client(self, timeout: float = 60.0):
        """An httpx client on the API that names itself (the custom header state-changing
        requests need, docs/SECURITY.md); use it as a context manager."""
        import httpx

        return httpx.Client(base_url=self.api, timeout=timeout, headers={"X-Studio-Client": "tests"})

    def memory_report(self, dump: Path, timeout: float = 60.0) -> dict:
        """The server's `studio.malloc.memory_report()`: SIGUSR1, then the new line of `dump`
        (the server must have been started with $STUDIO_MEMORY_DUMP = dump)."""
        import signal

        n = len(dump.read_text().splitlines()) if dump.exists() else 0
        self.proc.send_signal(signal.SIGUSR1)
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            lines = dump.read_text().splitlines() if dump.exists() else []
            if len(lines) > n:
                return json.loads(lines[-1])
            time.sleep(0.2)
        raise TimeoutError(f"no memory report within {timeout} s:\n{self.log()}")

    def log(self) -> str:
        self._log.flush()
        return self.log_path.read_text()[-4000:]

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self._log.close()


def wait_job(client, job_id: str, timeout: float = 120.0) -> dict:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        j = client.get(f"/api/jobs/{job_id}").json()
        if j["state"] in ("succeeded", "failed", "cancelled"):
            return j
        time.sleep(0.25)
    raise TimeoutError(f"job {job_id} still {j['state']} after {timeout} s: {json.dumps(j)[:400]}")


def until(fn, timeout: float = 30.0, every: float = 0.25):
    """fn()'s first truthy value, polled every `every` s; AssertionError after `timeout` s."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        v = fn()
        if v:
            return v
        time.sleep(every)
    raise AssertionError(f"condition not met within {timeout} s")


def dismiss_webgl_notice(page) -> None:
    """Close headless Chromium's own "Software WebGL" notice (there is no GPU), which would
    otherwise cover part of a screenshot."""
    page.evaluate("""() => { for (const e of document.querySelectorAll('div')) {
        if (e.textContent.startsWith('Software WebGL') && e.querySelector('button')) {
            e.querySelector('button').click(); return; } } }""")


def draw_3d_view(page, on: bool) -> bool:
    """Draw the page's 3-D view at its size (`on`) or shrink it to 2 × 2 px (the panels,
    which float above it, stay where they are). For browser tests that never look at the
    3-D view: software WebGL draws the full view at about one frame a second here, and every
    Playwright action waits for animation frames (a tab click: 8.9 s drawn, 1.4 s shrunk,
    `bench/bench_page_actions.py`). Waits for the view to exist."""
    page.locator('canvas[data-engine^="three"]').wait_for(state="attached", timeout=120_000)
    return page.evaluate("""(on) => {
        const c = document.querySelector('canvas[data-engine^="three"]');
        if (!c) return false;
        if (!document.getElementById('studio-test-no3d')) {
            const st = document.createElement('style');
            st.id = 'studio-test-no3d';
            st.textContent = '[data-studio-no3d] { width: 2px !important; height: 2px !important; }';
            document.head.appendChild(st);
        }
        if (on) delete c.parentElement.dataset.studioNo3d; else c.parentElement.dataset.studioNo3d = '1';
        return true; }""", on)
