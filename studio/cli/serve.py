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
import socket
import sys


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


def cmd_serve(a) -> int:
    import uvicorn

    from studio.api import create_api
    from studio.app import StudioApp, StudioConfig
    from studio.cli.common import die as _die
    from studio.errors import StudioError
    from sim.objects import ObjectFileError

    logging.basicConfig(level=logging.INFO if a.verbose else logging.WARNING,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    token = None
    if not is_loopback(a.host):
        token = os.environ.get("STUDIO_TOKEN") or secrets.token_urlsafe(18)
    if not (0 < a.port < 65536 and 0 < a.api_port < 65536) or (a.port == a.api_port and not a.headless):
        _die("--port and --api-port must be two different ports in 1..65535")
    cfg = StudioConfig(object=a.object, data_dir=a.data_dir, checkpoint=a.checkpoint, seed=a.seed,
                       render=not a.headless)
    app = StudioApp(cfg)
    try:
        app.start()
    except (StudioError, ObjectFileError, ValueError) as e:
        _die(f"cannot start the studio: {e}")
    view = proxy = None
    if not a.headless:
        from studio.web import WebView

        try:
            if token is None:
                view = WebView(app, host=a.host, port=a.port)
            else:
                inner = _free_port()
                view = WebView(app, host="127.0.0.1", port=inner)
                from studio.auth_proxy import TokenProxy

                proxy = TokenProxy(a.host, a.port, inner, token).start()
        except OSError as e:
            app.stop()
            _die(f"cannot serve the page on {a.host}:{a.port}: {e}")
    api = create_api(app, token=token)
    shown = a.host if a.host not in ("0.0.0.0", "::") else socket.gethostname()
    q = f"?token={token}" if token else ""
    if view is not None:
        print(f"studio: page http://{shown}:{a.port}/{q}", file=sys.stderr, flush=True)
    print(f"studio: API  http://{shown}:{a.api_port}/api (OpenAPI: /openapi.json, docs: /docs)",
          file=sys.stderr, flush=True)
    if token:
        print(f"studio: token {token}  (send 'Authorization: Bearer {token}')", file=sys.stderr, flush=True)
    config = uvicorn.Config(api, host=a.host, port=a.api_port, log_level="warning", access_log=False,
                            timeout_graceful_shutdown=2)
    try:
        uvicorn.Server(config).run()
    finally:
        if proxy is not None:
            proxy.stop()
        if view is not None:
            view.stop()
        app.stop()
    return 0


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
    s.add_argument("--verbose", action="store_true")
    s.set_defaults(fn=cmd_serve)
