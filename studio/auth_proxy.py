"""A token gate in front of the viser page for non-loopback binds.

viser has no authentication, so when the studio is served on a non-loopback address the
viser server listens on 127.0.0.1 (an internal port) and this TCP proxy listens on the
public address. The first request of each connection must carry the token, as
``?token=TOKEN`` (the link printed at start; answered with a cookie and a redirect) or
the ``studio_token`` cookie; the connection is then piped through unchanged (HTTP and the
websocket upgrade alike). Anything else gets 401.
"""
from __future__ import annotations

import asyncio
import hmac
import threading
from urllib.parse import parse_qs, urlsplit, urlunsplit, urlencode


class TokenProxy:
    def __init__(self, host: str, port: int, target_port: int, token: str):
        self.host, self.port, self.target_port, self.token = host, port, target_port, token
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
            self._server = self._loop.run_until_complete(asyncio.start_server(self._handle, self.host, self.port))
        except BaseException as e:
            self._error = e
            self._ready.set()
            return
        self._ready.set()
        self._loop.run_forever()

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
            resp = (f"HTTP/1.1 302 Found\r\nLocation: {loc}\r\nSet-Cookie: studio_token={self.token}; "
                    f"HttpOnly; SameSite=Strict; Path=/\r\nContent-Length: 0\r\nConnection: close\r\n\r\n")
            return True, resp.encode()
        for h in text.split("\r\n")[1:]:
            if h.lower().startswith("cookie:"):
                for part in h.split(":", 1)[1].split(";"):
                    k, _, v = part.strip().partition("=")
                    if k == "studio_token" and hmac.compare_digest(v.encode(), self.token.encode()):
                        return True, None
        return False, None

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
            await writer.drain()
            writer.close()
            return
        try:
            ur, uw = await asyncio.open_connection("127.0.0.1", self.target_port)
        except OSError:
            writer.close()
            return
        uw.write(head)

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
