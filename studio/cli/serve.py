"""`studio serve`: the studio in one process — sim thread, viser page, HTTP API.

    studio serve [--host 127.0.0.1] [--port 8080] [--api-port 8081] [--object NAME_OR_PATH]
                 [--checkpoint CKPT] [--headless] [--data-dir runs/studio]

Loopback by default. Bound to any other address, a random token is generated (or taken
from $STUDIO_TOKEN) and printed; the API then wants ``Authorization: Bearer TOKEN`` and
the viser page is reached through a token gate (`studio.auth_proxy`).
"""
from __future__ import annotations

import ipaddress
import logging
import os
import secrets
import signal
import socket
import sys
import threading
import time


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _free_port() -> int:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    p = s.getsockname()[1]
    s.close()
    return p


def _uvicorn_server(config, on_stop=None):
    """uvicorn's server with the studio's signal handling: SIGINT, SIGTERM and SIGHUP all
    ask for the same clean stop, and the first one starts `on_stop` (ending the jobs) at
    once. uvicorn 0.57 re-raises a captured SIGTERM after its own shutdown, which killed the
    process before the studio's cleanup ran (job children were orphaned); here nothing is
    re-raised. A second signal makes uvicorn drop open connections."""
    import contextlib

    import uvicorn

    class Server(uvicorn.Server):
        stop_signal: int | None = None

        @contextlib.contextmanager
        def capture_signals(self):
            def on_signal(sig, frame):
                if self.stop_signal is None and on_stop is not None:
                    threading.Thread(target=on_stop, name="studio-stop-jobs", daemon=True).start()
                self.stop_signal = self.stop_signal or sig
                self.handle_exit(sig, frame)

            for s in STOP_SIGNALS:
                signal.signal(s, on_signal)
            try:
                yield
            finally:        # cleanup follows in cmd_serve; a late signal must not kill it
                for s in STOP_SIGNALS:
                    signal.signal(s, _late_signal)

    return Server(config)


STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


def _late_signal(sig, frame) -> None:
    print(f"studio: {signal.Signals(sig).name} while stopping: still stopping (jobs are being ended)",
          file=sys.stderr, flush=True)


def _recover(store) -> None:
    """Partial episodes a killed writer (a job child, a recording) left behind become valid
    files before anything lists the datasets."""
    try:
        for r in store.recover_datasets():
            print(f"studio: recovered {r}", file=sys.stderr, flush=True)
    except (OSError, ValueError) as e:
        print(f"studio: recovering partial episodes failed: {e}", file=sys.stderr, flush=True)


def _stop_resource_tracker() -> None:
    """Stop and reap multiprocessing's resource tracker (a child of this process since the
    first job): in a container whose PID 1 does not reap orphans, a child left unreaped at
    exit stays a zombie. Runs after the jobs' queues are gone (their semaphores unregister
    through the tracker)."""
    import gc
    from multiprocessing import resource_tracker

    gc.collect()
    stop = getattr(resource_tracker._resource_tracker, "_stop", None)
    if stop is not None:
        try:
            stop()
        except Exception:  # noqa: BLE001 - best effort at exit
            pass


def cmd_serve(a) -> int:
    from sim.objects import ObjectFileError
    from studio.api import create_api
    from studio.app import StudioApp, StudioConfig
    from studio.cli.common import die as _die
    from studio.errors import StudioError
    from studio.security import OriginPolicy
    from studio.store import Store

    logging.basicConfig(level=logging.INFO if a.verbose else logging.WARNING,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    token = None
    if not is_loopback(a.host):
        token = os.environ.get("STUDIO_TOKEN") or secrets.token_urlsafe(18)
    if not (0 < a.port < 65536 and 0 < a.api_port < 65536) or (a.port == a.api_port and not a.headless):
        _die("--port and --api-port must be two different ports in 1..65535")
    # Signals that arrive before uvicorn runs (a slow start) stop the start cleanly too.
    for s in STOP_SIGNALS:
        signal.signal(s, signal.default_int_handler)
    cfg = StudioConfig(object=a.object, data_dir=a.data_dir, checkpoint=a.checkpoint, seed=a.seed,
                       render=not a.headless)
    store = Store(cfg.data_dir)
    _recover(store)
    app = StudioApp(cfg, store=store)
    from studio.jobs.specs import RESUMABLE

    followed = {j.rerun_of for j in app.jobs.loaded} | {j.resume_of for j in app.jobs.loaded}
    for j in app.jobs.loaded[-5:]:
        if j.state == "interrupted" and j.id not in followed:
            how = (f"POST /api/jobs/{j.id}/resume continues it" if j.kind in RESUMABLE
                   else f"POST /api/jobs/{j.id}/rerun runs it again")
            print(f"studio: job {j.id} ({j.kind}) was interrupted by a stop; {how}", file=sys.stderr, flush=True)
    view = proxy = None
    try:
        app.start()
    except (StudioError, ObjectFileError, ValueError) as e:
        app.stop()
        _die(f"cannot start the studio: {e}")
    except KeyboardInterrupt:
        app.stop()
        return 130
    policy = OriginPolicy.for_bind(a.host, [a.port, a.api_port], token_mode=token is not None)
    if not a.headless:
        from studio.web import WebView

        try:
            if token is None:
                view = WebView(app, host=a.host, port=a.port, policy=policy, api_port=a.api_port,
                               shadows=not a.no_shadows)
            else:
                from studio.auth_proxy import TokenProxy

                inner, secret = _free_port(), secrets.token_urlsafe(24)
                view = WebView(app, host="127.0.0.1", port=inner, policy=policy, proxy_secret=secret,
                               api_port=a.api_port, shadows=not a.no_shadows)
                proxy = TokenProxy(a.host, a.port, inner, token, secret).start()
        except (OSError, RuntimeError) as e:
            if view is not None:
                view.stop()
            app.stop()
            _die(f"cannot serve the page on {a.host}:{a.port}: {e}")
    # the page's keyboard box (an iframe on the API port) comes with the page's session cookie
    api = create_api(app, token=token, policy=policy, session_ok=None if proxy is None else proxy.session_ok)
    shown = a.host if a.host not in ("0.0.0.0", "::") else socket.gethostname()
    q = f"?token={token}" if token else ""
    if view is not None:
        print(f"studio: page http://{shown}:{a.port}/{q}", file=sys.stderr, flush=True)
    print(f"studio: API  http://{shown}:{a.api_port}/api (OpenAPI: /openapi.json, docs: /docs)",
          file=sys.stderr, flush=True)
    if token:
        print(f"studio: token {token}  (send 'Authorization: Bearer {token}')", file=sys.stderr, flush=True)
    import uvicorn

    config = uvicorn.Config(api, host=a.host, port=a.api_port, log_level="warning", access_log=False,
                            timeout_graceful_shutdown=2)
    server = _uvicorn_server(config, on_stop=app.jobs.shutdown)
    try:
        server.run()
    except KeyboardInterrupt:
        pass
    finally:
        for s in STOP_SIGNALS:
            signal.signal(s, _late_signal)
        why = signal.Signals(server.stop_signal).name if server.stop_signal else "the API server ended"
        print(f"studio: stopping ({why}): ending jobs, closing recordings", file=sys.stderr, flush=True)
        t0 = time.monotonic()
        app.jobs.shutdown()     # first: job children must not outlive the server
        t_jobs = time.monotonic() - t0
        if proxy is not None:
            proxy.stop()
        if view is not None:
            view.stop()
        app.stop()
        _recover(store)         # a job child killed at the stop leaves its episode as .partial
        _stop_resource_tracker()
        print(f"studio: stopped ({t_jobs:.1f} s for the jobs, {time.monotonic() - t0:.1f} s in all)",
              file=sys.stderr, flush=True)
    # Everything is stopped, closed and reaped: skip the interpreter's teardown of torch,
    # MuJoCo and EGL (4 s on a loaded machine, during which a supervisor sees a process
    # that has not yet obeyed its SIGTERM).
    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


#: the top-level commands register() adds (studio.cli registers only the modules a command needs)
COMMANDS = ('serve',)


def register(sub, groups) -> None:
    s = sub.add_parser("serve", help="the web studio (viser page + REST API)")
    s.add_argument("--host", default="127.0.0.1", help="bind address (non-loopback needs the printed token)")
    s.add_argument("--port", type=int, default=8080, help="viser page port")
    s.add_argument("--api-port", type=int, default=8081, help="HTTP API port")
    s.add_argument("--object", default="rectangle", help="library name or path to a .toml object file")
    s.add_argument("--checkpoint", default=None, help="policy checkpoint (default: checkpoints/generalist)")
    s.add_argument("--headless", action="store_true", help="serve only the API (no viser page, no rendering)")
    s.add_argument("--data-dir", default="runs/studio", help="goals, datasets, checkpoints, job folders")
    s.add_argument("--seed", type=int, default=0, help="initial scene seed")
    s.add_argument("--no-shadows", action="store_true",
                   help="pages start without shadows in the 3-D view (each page can switch them in its Teleop panel); "
                        "a browser without a GPU acts on the page about 1.5x faster without")
    s.add_argument("--verbose", action="store_true")
    s.set_defaults(fn=cmd_serve)
