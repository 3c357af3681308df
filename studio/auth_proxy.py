"""A token gate in front of the viser page for non-loopback binds.

viser has no authentication, so when the studio is served on a non-loopback address the
viser server listens on 127.0.0.1 (an internal port) and this TCP proxy listens on the
public address. The first request of each connection must carry the token as
``?token=TOKEN`` (the link printed at start: answered with a redirect and a cookie holding
a random *session id*, never the token) or that session cookie; the connection is then
piped through (HTTP and the websocket upgrade alike) with one header added,
``X-Studio-Proxy: SECRET``: a per-process secret the inner viser port insists on
(`studio.security.websocket_guard`), so a local user who finds the inner port cannot use
it. Anything else gets 401. viser answers one HTTP request per connection, so checking
the first request of a connection covers every request.
"""
from __future__ import annotations

import asyncio
import hmac
import secrets
import threading
import time
from urllib.parse import parse_qs, urlencode, urlsplit, urlunsplit

from studio.security import PROXY_HEADER, SESSION_COOKIE, session_ids

SESSION_TTL_S = 12 * 3600.0
MAX_SESSIONS = 1000
MAX_HEAD_BYTES = 64 * 1024


class TokenProxy:
    def __init__(self, host: str, port: int, target_port: int, token: str, proxy_secret: str):
        self.host, self.port, self.target_port, self.token = host, port, target_port, token
        self.proxy_secret = proxy_secret
        self._sessions: dict[str, float] = {}        # session id -> expiry (monotonic s)
        self._lock = threading.Lock()
        self._loop = asyncio.new_event_loop()
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="studio-token-proxy", daemon=True)

    def start(self) -> "TokenProxy":
        self._thread.start()
        self._ready.wait(10)
        if self._error:
            raise self._error
        return self

    def _run(self) -> None:
        asyncio.set_event_loop(self._loop)
        try:
            self._server = self._loop.run_until_complete(
                asyncio.start_server(self._handle, self.host, self.port, limit=MAX_HEAD_BYTES))
        except BaseException as e:
            self._error = e
            self._ready.set()
            return
        self._ready.set()
        self._loop.run_forever()

    # ------------------------------------------------------------------ sessions
    def new_session(self) -> str:
        sid = secrets.token_urlsafe(24)
        now = time.monotonic()
        with self._lock:
            for k in [k for k, exp in self._sessions.items() if exp < now]:
                del self._sessions[k]
            while len(self._sessions) >= MAX_SESSIONS:      # the oldest goes first
                del self._sessions[min(self._sessions, key=self._sessions.get)]
            self._sessions[sid] = now + SESSION_TTL_S
        return sid

    def session_ok(self, sid: str) -> bool:
        with self._lock:
            exp = self._sessions.get(sid)
        return exp is not None and exp >= time.monotonic()

    # ------------------------------------------------------------------- requests
    def _ok(self, head: bytes) -> tuple[bool, bytes | None]:
        """(authorised, redirect response or None) for the request head."""
        try:
            text = head.decode("latin-1")
            line = text.split("\r\n", 1)[0]
            method, target, _ = line.split(" ", 2)
        except ValueError:
            return False, None
        url = urlsplit(target)
        q = parse_qs(url.query)
        given = (q.get("token") or [""])[0]
        if given and hmac.compare_digest(given.encode(), self.token.encode()):
            rest = {k: v for k, v in q.items() if k != "token"}
            loc = urlunsplit(("", "", url.path or "/", urlencode(rest, doseq=True), ""))
            resp = (f"HTTP/1.1 302 Found\r\nLocation: {loc}\r\nSet-Cookie: {SESSION_COOKIE}={self.new_session()}; "
                    f"HttpOnly; SameSite=Strict; Path=/\r\nContent-Length: 0\r\nConnection: close\r\n\r\n")
            return True, resp.encode()
        for h in text.split("\r\n")[1:]:
            if h.lower().startswith("cookie:") and any(map(self.session_ok, session_ids(h.split(":", 1)[1]))):
                return True, None
        return False, None

    def _forward_head(self, head: bytes) -> bytes:
        """The request head as the inner port gets it: any client-sent X-Studio-Proxy
        dropped, the secret added."""
        lines = head[:-4].split(b"\r\n")
        keep = [ln for ln in lines[1:] if not ln.lower().startswith(PROXY_HEADER.encode() + b":")]
        return b"\r\n".join([lines[0], *keep, f"{PROXY_HEADER}: {self.proxy_secret}".encode()]) + b"\r\n\r\n"

    async def _handle(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            head = await asyncio.wait_for(reader.readuntil(b"\r\n\r\n"), 15)
        except Exception:
            writer.close()
            return
        ok, redirect = self._ok(head)
        if not ok or redirect is not None:
            body = b"token required: open the link printed at start"
            writer.write(redirect or b"HTTP/1.1 401 Unauthorized\r\nContent-Type: text/plain\r\nContent-Length: "
                         + str(len(body)).encode() + b"\r\nConnection: close\r\n\r\n" + body)
            try:
                await writer.drain()
            finally:
                writer.close()
            return
        try:
            ur, uw = await asyncio.open_connection("127.0.0.1", self.target_port)
        except OSError:
            writer.close()
            return
        uw.write(self._forward_head(head))

        async def pipe(r, w):
            try:
                while data := await r.read(65536):
                    w.write(data)
                    await w.drain()
            except Exception:
                pass
            finally:
                try:
                    w.close()
                except Exception:
                    pass

        await asyncio.gather(pipe(reader, uw), pipe(ur, writer))

    def stop(self) -> None:
        self._loop.call_soon_threadsafe(self._loop.stop)
