"""Hostile input and cross-site control against a real `studio serve` (page + API on
loopback): another site's page, DNS rebinding, body-less cross-site POSTs, huge bodies,
huge integers, unbounded unknown keys, names with a trailing newline (docs/SECURITY.md).
Token mode (session cookie, the inner viser port) is in tests/test_api.py; the keyboard box in
token mode, and framed by another page, is here."""
from __future__ import annotations

import asyncio
import json

import httpx
import pytest

from tools.studio_server import NO_SHADOWS, StudioServer

EVIL = "http://evil.example"
H = {"X-Studio-Client": "tests"}


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    s = StudioServer(tmp_path_factory.mktemp("studio_sec"), extra=NO_SHADOWS).wait()
    yield s
    s.stop()


@pytest.fixture(scope="module")
def api(server):
    with httpx.Client(base_url=server.api, timeout=30.0) as c:
        yield c


BODYLESS = ["/api/scene/reset", "/api/teleop/stop", "/api/control/take", "/api/run/stop", "/api/control/release"]


def test_cross_origin_and_rebinding_refused_on_the_api(server, api):
    for path in BODYLESS:
        # another site's page: refused whatever it sends
        assert api.post(path, headers={"Origin": EVIL}).status_code == 403, path
        assert api.post(path, headers={"Origin": EVIL, **H}).status_code == 403, path
        assert api.post(path, headers={"Origin": "null"}, json={}).status_code == 403, path
        assert api.post(path, headers={"Sec-Fetch-Site": "cross-site"}, json={}).status_code == 403, path
        # a body-less POST with a browser's marks but neither JSON nor the studio header
        # (a form or a no-cors fetch from a browser that left Origin out)
        for mark in ({"Referer": f"{EVIL}/page"}, {"Sec-Fetch-Mode": "no-cors"}, {"Cookie": "a=b"}):
            r = api.post(path, headers=mark)
            assert r.status_code == 415 and "X-Studio-Client" in r.json()["detail"], (path, mark)
        r = api.post(path, content=b"a=b", headers={"content-type": "application/x-www-form-urlencoded"})
        assert r.status_code == 415, path
    assert api.post("/api/scene", content=b'{"seed": 1}', headers={"content-type": "text/plain"}).status_code == 415
    # a script's body-less POST (no browser marks: curl, httpx, the contract checks) passes
    assert api.post("/api/teleop/stop").status_code == 200
    # DNS rebinding: the page's own domain resolves to 127.0.0.1, the Host header says so
    for path in ("/api/health", "/api/state", "/openapi.json"):
        r = api.get(path, headers={"Host": f"evil.example:{server.api_port}"})
        assert r.status_code == 403 and "Host" in r.json()["detail"], path
    # the studio's own origins and scripts pass
    for origin in (f"http://127.0.0.1:{server.api_port}", f"http://localhost:{server.port}"):
        assert api.post("/api/control/release", headers={"Origin": origin}).status_code == 200, origin
    assert api.post("/api/control/release", headers=H).status_code == 200
    assert api.post("/api/control/release", json={}).status_code == 200
    assert api.get("/api/health", headers={"Host": f"localhost:{server.api_port}"}).status_code == 200
    # a foreign origin on another port of this host is foreign too
    assert api.post("/api/control/release", json={}, headers={"Origin": "http://127.0.0.1:9"}).status_code == 403


def test_cross_origin_and_rebinding_refused_on_the_page_websocket(server):
    import viser
    import websockets

    async def ws(headers):
        async with websockets.connect(f"ws://127.0.0.1:{server.port}", subprotocols=[f"viser-v{viser.__version__}"],
                                      additional_headers=headers, max_size=2**27, open_timeout=20) as w:
            return len(await asyncio.wait_for(w.recv(), 20))

    assert asyncio.run(ws({"Origin": f"http://127.0.0.1:{server.port}"})) > 16      # the page itself
    assert asyncio.run(ws({})) > 16                                                  # a local script
    for hdr in ({"Origin": EVIL}, {"Origin": "null"}, {"Origin": f"http://127.0.0.1:{server.port + 1}"},
                {"Host": f"evil.example:{server.port}"}):
        with pytest.raises(websockets.exceptions.InvalidStatus) as e:
            asyncio.run(ws(hdr))
        assert e.value.response.status_code == 403, hdr
    # one connection per request: the page's HTTP server (websockets) closes each after its
    # response, and a pooled connection reused after that close reads "disconnected"
    assert httpx.get(server.page, timeout=10).status_code == 200
    assert httpx.get(server.page, headers={"Host": f"evil.example:{server.port}"}, timeout=10).status_code == 403


def test_body_size_limit(api):
    big = json.dumps({"toml": "x" * (2 << 20)}).encode()
    r = api.post("/api/objects", content=big, headers={"content-type": "application/json"})
    assert r.status_code == 413

    def chunks():                      # no Content-Length: counted as it arrives
        for _ in range(40):
            yield b" " * 65536

    r = api.post("/api/objects", content=chunks(), headers={"content-type": "application/json"})
    assert r.status_code == 413
    assert api.get("/api/health").status_code == 200      # the server is fine afterwards


def test_huge_integers_get_4xx_everywhere(api):
    huge = "9" * 400
    bodies = [
        ("/api/jobs", '{"kind": "sweep", "params": {"hz": %s}}' % huge),
        ("/api/jobs", '{"kind": "sweep", "params": {"samples": %s}}' % huge),
        ("/api/jobs", '{"kind": "train", "params": {"lr": %s}}' % huge),
        ("/api/jobs", '{"kind": "train", "params": {"steps": -%s}}' % huge),
        ("/api/jobs", '{"kind": "finetune", "params": {"sim_minutes": %s}}' % huge),
        ("/api/jobs", '{"kind": "eval", "params": {"seed": %s}}' % huge),
        ("/api/teleop/target", '{"x": %s, "y": 0, "z": 0.1}' % huge),
        ("/api/teleop/settings", '{"limits": {"x": [0.3, %s]}}' % huge),
        ("/api/scene", '{"seed": %s}' % huge),
        ("/api/run/insert", '{"speed": %s}' % huge),
        ("/api/jobs", '{"kind": "sweep", "params": {"hz": %s}}' % ("9" * 5000)),     # over int parsing's limit
    ]
    with httpx.Client(base_url=api.base_url, timeout=30) as c:     # one keep-alive connection throughout
        for path, body in bodies:
            r = c.post(path, content=body, headers={"content-type": "application/json"})
            assert 400 <= r.status_code < 500, (path, body[:60], r.status_code, r.text[:200])
            assert len(r.content) < 4000
        assert c.get("/api/jobs/x", params={"after": huge}).status_code == 404
        assert c.get("/api/jobs/abc/events", params={"after": huge}).status_code == 422
        assert c.get(f"/api/datasets/x/episodes/ab/frames/{huge}").status_code == 422
        assert c.get("/api/health").status_code == 200


def test_unknown_keys_are_not_echoed_unbounded(api):
    many = {f"key{i}": 1 for i in range(50_000)}            # 0.6 MB, under the body limit
    r = api.post("/api/scene", json=many)
    assert r.status_code == 422 and len(r.content) < 10_000 and len(r.json()["detail"]) <= 21
    r = api.post("/api/jobs", json={"kind": "sweep", "params": many})
    assert r.status_code == 400 and len(r.content) < 2_000 and "more" in r.json()["detail"]
    long_key = {"k" * 50_000: 1}
    r = api.post("/api/jobs", json={"kind": "sweep", "params": long_key})
    assert r.status_code == 400 and len(r.content) < 2_000
    r = api.post("/api/scene", json=long_key)
    assert r.status_code == 422 and len(r.content) < 2_000


def test_names_with_a_trailing_newline_are_refused(server, api):
    cases = [({"kind": "sweep", "params": {"dataset": "abc\n"}}, 400),
             ({"kind": "train", "params": {"out": "ck\n"}}, 400),
             ({"kind": "train", "params": {"datasets": ["abc\n"]}}, 400),
             ({"kind": "eval", "params": {"objects": ["rectangle\n"]}}, 400),
             ({"kind": "eval", "params": {"checkpoint": "generalist\n"}}, 400)]
    for body, code in cases:
        r = api.post("/api/jobs", json=body)
        assert r.status_code == code, (body, r.text)
    assert api.post("/api/recording/start", json={"dataset": "abc\n"}).status_code == 422
    assert api.post("/api/policy", json={"checkpoint": "ck\n"}).status_code == 422
    assert api.post("/api/scene", json={"object": "rectangle\n"}).status_code in (400, 404)
    from pathlib import Path

    obj = (Path(__file__).parent / "data" / "hex-12.toml").read_text().replace(
        'name = "hex-12"', 'name = "evil\\n"')
    assert 'name = "evil\\n"' in obj
    r = api.post("/api/objects", json={"toml": obj})
    assert r.status_code in (400, 422), r.text
    assert not list((server.data_dir / "objects").glob("evil*"))
    assert not [p for p in (server.data_dir / "datasets").iterdir() if "\n" in p.name]


def _foreign_page(api_port: int):
    """Another site's page on a loopback port of its own that frames the keyboard box."""
    import http.server
    import threading

    body = (f'<html><body><iframe id="f" src="http://127.0.0.1:{api_port}/teleop/keys?client=web-0" '
            'style="width:600px;height:90px"></iframe></body></html>').encode()

    class Page(http.server.BaseHTTPRequestHandler):
        def do_GET(self):
            self.send_response(200)
            self.send_header("Content-Type", "text/html")
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *a):
            pass

    srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Page)
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    return srv


def test_the_keyboard_box_jogs_in_token_mode_and_no_other_page_may_frame_it(tmp_path):
    """The Teleop panel's keyboard box is an iframe of the API port: bound to 0.0.0.0 with a
    token, the page's session (its cookie) lets the box in and a key jogs the arm as that
    browser client. Another page (here on its own loopback port: the same site, so the
    SameSite cookie alone would not stop it) that frames the box gets it refused by the
    box's CSP frame-ancestors, so a user cannot be made to type jogs into it."""
    from playwright.sync_api import sync_playwright

    from tools.studio_server import draw_3d_view, launch_chromium, until

    token = "keys-box-token"
    s = StudioServer(tmp_path, host="0.0.0.0", env={"STUDIO_TOKEN": token}, extra=NO_SHADOWS)
    hdr = {"Authorization": f"Bearer {token}", **H}
    foreign = None
    try:
        s.wait(headers=hdr)
        with sync_playwright() as p:
            b = launch_chromium(p)
            ctx = b.new_context(viewport={"width": 1100, "height": 800})
            pg = ctx.new_page()
            pg.goto(s.page + f"?token={token}")
            pg.get_by_role("tab", name="Teleop", exact=True).wait_for(timeout=120_000)
            draw_3d_view(pg, False)
            pg.get_by_role("tab", name="Teleop", exact=True).click()
            assert not pg.get_by_label("Shadows", exact=True).is_checked()     # --no-shadows reached the page
            box = pg.frame_locator('iframe[title="Keyboard and gamepad jog"]').locator("#box")
            box.click(timeout=60_000)
            box.press("w")
            st = until(lambda: (r := httpx.get(s.api + "/api/state", headers=hdr).json())["target_source"] == "keys"
                       and r, 30)
            assert st["driver"].startswith("web-")
            # the same box framed by another page, in the same browser (the session cookie
            # goes with it): refused by the browser, nothing of the box loads
            foreign = _foreign_page(s.api_port)
            other = ctx.new_page()
            other.goto(f"http://127.0.0.1:{foreign.server_address[1]}/")
            other.wait_for_timeout(3000)
            framed = [f for f in other.frames if f != other.main_frame]
            assert framed and all(f.locator("#box").count() == 0 for f in framed), [f.url for f in framed]
            b.close()
    finally:
        if foreign is not None:
            foreign.shutdown()
        s.stop()
