"""Who may drive the studio from where: Host and Origin checks for every port (the REST API,
the viser page and its websocket, the token gate in front of it). docs/SECURITY.md has the
threat model.

A web page on another site runs in the user's browser, which can reach the studio's
loopback ports. Three rules stop it from driving the studio:

- **Host**: the request's ``Host`` must name this studio (a loopback name or the bound
  address). A page whose own domain resolves to 127.0.0.1 (DNS rebinding) sends its own
  domain here and is refused.
- **Origin**: when a browser sends ``Origin`` (every cross-origin request, every websocket
  handshake, every POST), it must be one of the studio's own origins: a host accepted above
  on one of the studio's ports (page, API). ``Sec-Fetch-Site: cross-site`` is refused too.
- **State-changing requests** (POST, PUT, PATCH, DELETE) that carry a body or a browser's
  marks (Origin, Referer, Cookie, Sec-Fetch-*) need ``Content-Type: application/json`` or
  the ``X-Studio-Client`` header (anything but a browser's own origin): a browser cannot
  send either cross-site without a CORS preflight, which the studio never grants, so a
  cross-site form POST fails even where Origin is missing. A body-less POST with none of
  those marks comes from a script (curl, a CI job), not from a page, and passes.

In token mode bound to a wildcard address (``0.0.0.0``, ``::``) the names the machine is
reached by are unknown: any Host is accepted and Origin must name the host the request was
sent to (same origin); the token (or the session cookie of the token gate) keeps others
out, and a rebinding page has neither (cookies belong to the name, not the address).
"""
from __future__ import annotations

import hmac
import http
from dataclasses import dataclass
from urllib.parse import urlsplit

LOOPBACK_NAMES = frozenset({"127.0.0.1", "localhost", "::1"})
WILDCARD_BINDS = frozenset({"0.0.0.0", "::", ""})
CLIENT_HEADER = "x-studio-client"      # scripts may send it instead of a JSON content type
# Headers every current browser adds to a page's POST (Origin on every non-GET request,
# Sec-Fetch-* since 2020, Referer and Cookie on forms): a request with none is not a page's.
BROWSER_MARKS = ("origin", "referer", "cookie", "sec-fetch-site", "sec-fetch-mode", "sec-fetch-dest")
PROXY_HEADER = "x-studio-proxy"        # the token gate's secret for the inner viser port
SESSION_COOKIE = "studio_session"      # the token gate's session (a random id, never the token)
STATE_CHANGING = frozenset({"POST", "PUT", "PATCH", "DELETE"})


def session_ids(cookie_header: str | None) -> list[str]:
    """The token gate's session ids (`SESSION_COOKIE`) in one ``Cookie`` header's value."""
    out = []
    for part in (cookie_header or "").split(";"):
        k, _, v = part.strip().partition("=")
        if k == SESSION_COOKIE and v:
            out.append(v)
    return out


def split_host(value: str | None) -> tuple[str | None, int | None]:
    """``"host:port"`` / ``"[::1]:8080"`` / ``"host"`` -> (lowercase host, port or None).
    (None, None) for an empty or malformed value."""
    if not value or len(value) > 300:
        return None, None
    try:
        u = urlsplit("//" + value.strip())
        host, port = u.hostname, u.port
    except ValueError:
        return None, None
    return (host.lower() if host else None), port


@dataclass(frozen=True)
class OriginPolicy:
    """hosts: accepted Host names (lowercase), None = any (token mode, wildcard bind);
    ports: the studio's own ports (page, API), for Origin."""

    hosts: frozenset[str] | None
    ports: frozenset[int]

    @classmethod
    def for_bind(cls, host: str, ports, token_mode: bool) -> "OriginPolicy":
        h = (host or "").strip("[]").lower()
        if token_mode and h in WILDCARD_BINDS:
            return cls(None, frozenset(int(p) for p in ports))
        return cls(LOOPBACK_NAMES | {h}, frozenset(int(p) for p in ports))

    def host_ok(self, host_header: str | None) -> bool:
        h, _ = split_host(host_header)
        if h is None:
            return False
        return self.hosts is None or h in self.hosts

    def origin_ok(self, origin: str | None, host_header: str | None) -> bool:
        if not origin or len(origin) > 300:
            return False
        try:
            u = urlsplit(origin)
            h, port = u.hostname, u.port
        except ValueError:
            return False
        if u.scheme not in ("http", "https") or not h:
            return False
        port = port or (443 if u.scheme == "https" else 80)
        if port not in self.ports:
            return False
        if self.hosts is None:
            return h.lower() == split_host(host_header)[0]
        return h.lower() in self.hosts

    def refuse_http(self, method: str, headers) -> tuple[int, str] | None:
        """(status, reason) to refuse a request with, or None to let it through.
        `headers`: a case-insensitive mapping (Starlette / websockets Headers)."""
        host = headers.get("host")
        if not self.host_ok(host):
            return 403, (f"Host {str(host)[:80]!r} is not this studio's address (open it as "
                         f"http://127.0.0.1:PORT or the address it was started on)")
        origin = headers.get("origin")
        origin_ok = origin is not None and self.origin_ok(origin, host)
        if origin is not None and not origin_ok:
            return 403, f"cross-origin request from {origin[:80]!r} refused: only the studio's own pages may drive it"
        if headers.get("sec-fetch-site") == "cross-site":
            return 403, "cross-site request refused: only the studio's own pages may drive it"
        if method.upper() in STATE_CHANGING and not origin_ok:
            ctype = (headers.get("content-type") or "").split(";")[0].strip().lower()
            # A script (curl, httpx, the CI examples) sends a body-less POST with none of a
            # browser's marks and may: no page can make a browser send a request without
            # them. Anything with a body, or with a browser's marks, must be JSON or carry
            # the studio header.
            browser = any(headers.get(h) is not None for h in BROWSER_MARKS)
            if (ctype or browser) and ctype != "application/json" and headers.get(CLIENT_HEADER) is None:
                return 415, ("state-changing requests need 'Content-Type: application/json' (a JSON body, "
                             "{} will do) or an 'X-Studio-Client' header")
        return None


def websocket_guard(policy: OriginPolicy, proxy_secret: str | None = None):
    """A ``process_request(connection, request)`` check for a websockets server (viser's
    page and websocket): refuse (403) a foreign Host, a foreign Origin, and in token mode
    any request that did not come through the token gate (which adds ``X-Studio-Proxy``
    with a per-process secret). Returns None to let the request through."""

    def one(hdr, name: str) -> str | None:
        values = hdr.get_all(name)      # a repeated Host / Origin is refused, not guessed at
        if len(values) > 1:
            raise ValueError(f"{name} repeated")
        return values[0] if values else None

    def check(connection, request):
        hdr = request.headers
        try:
            given, host, origin = one(hdr, PROXY_HEADER), one(hdr, "Host"), one(hdr, "Origin")
        except ValueError as e:
            return connection.respond(http.HTTPStatus.FORBIDDEN, f"{e}\n")
        if proxy_secret is not None:
            if not hmac.compare_digest((given or "").encode(), proxy_secret.encode()):
                return connection.respond(http.HTTPStatus.FORBIDDEN, "only through the token gate\n")
        if not policy.host_ok(host):
            return connection.respond(http.HTTPStatus.FORBIDDEN, "Host is not this studio's address\n")
        if origin is not None and not policy.origin_ok(origin, host):
            return connection.respond(http.HTTPStatus.FORBIDDEN, "cross-origin connection refused\n")
        return None

    return check
