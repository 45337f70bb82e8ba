"""Which web pages may use the service: the `Origin` check of every request and WebSocket handshake.

A browser sends `Origin` (scheme://host[:port] of the page that makes the request) with every cross-origin
request, every POST and every WebSocket handshake; other clients (curl, httpx, `api.client`, a controller)
send none. Without this check any page a user opens could drive a local server's `/v1/stream` and read its
answers (cross-site WebSocket hijacking: the same-origin policy does not cover WebSockets), or fire POSTs at
`/v1` (a "simple" cross-origin POST is sent, only its answer is hidden from the page).

The rule (docs/api.md, "Browsers: Origin, CORS and the stream's token"): a request or handshake without
`Origin` passes (the bearer token, when set, is its guard); one with `Origin` passes when it is the server's
own origin (the scheme of the connection, http or https, and its `Host` header) or is listed in
PCW_ALLOWED_ORIGINS; any other is refused before anything is done for it: HTTP 403 with a JSON body, or for a
WebSocket handshake a 403 denial response (close 1008 where the server cannot send one).
"""

from __future__ import annotations

import json
from urllib.parse import urlsplit

from starlette.types import ASGIApp, Receive, Scope, Send

from .errors import error_body

DEFAULT_PORTS = {"http": 80, "https": 443}
SCHEME_OF = {"http": "http", "https": "https", "ws": "http", "wss": "https"}  # a handshake's page scheme


def normal_origin(origin: str) -> str | None:
    """scheme://host[:port] in lower case, the port left out when it is the scheme's default (as a browser
    writes an Origin), or None when `origin` is not an http(s) origin (e.g. "null", sent by sandboxed frames
    and file:// pages)."""
    try:
        parts = urlsplit(origin.strip())
        port = parts.port
    except ValueError:
        return None
    scheme = parts.scheme.lower()
    if scheme not in DEFAULT_PORTS or not parts.hostname or parts.path not in ("", "/") or parts.query:
        return None
    host = parts.hostname.lower()
    host = f"[{host}]" if ":" in host else host  # an IPv6 address, bracketed as in a URL
    return f"{scheme}://{host}" if port in (None, DEFAULT_PORTS[scheme]) else f"{scheme}://{host}:{port}"


def own_origin(scope: Scope) -> str | None:
    """The origin of a page served by this server on this connection: the connection's scheme and the
    request's Host header (None without a Host header)."""
    headers = dict(scope.get("headers", ()))
    host = headers.get(b"host")
    if not host:
        return None
    scheme = SCHEME_OF.get(scope.get("scheme", "http"), "http")
    return normal_origin(f"{scheme}://{host.decode('latin-1')}")


def origin_allowed(origin: str, scope: Scope, allowed: frozenset[str]) -> bool:
    """Whether a request carrying this Origin header may go on (same origin, or in the allow-list; the
    allow-list entry "*" allows any origin)."""
    if "*" in allowed:
        return True
    mine = normal_origin(origin)
    if mine is None:
        return origin.strip() in allowed  # e.g. "null", only when listed literally
    return mine == own_origin(scope) or mine in allowed


def parse_allowed(values: list[str]) -> frozenset[str]:
    """PCW_ALLOWED_ORIGINS' entries, normalised (ValueError naming an entry that is not an origin)."""
    out = set()
    for v in values:
        v = v.strip()
        if not v:
            continue
        if v in ("*", "null"):
            out.add(v)
            continue
        norm = normal_origin(v)
        if norm is None:
            raise ValueError(f"{v!r} is not an origin (scheme://host[:port], http or https, no path), '*' or "
                             f"'null'")
        out.add(norm)
    return frozenset(out)


class OriginGate:
    """ASGI middleware: refuses a request or WebSocket handshake whose Origin is neither the server's own nor
    allowed, before the request reaches anything else (no body read, no token check, no solve)."""

    def __init__(self, app: ASGIApp, allowed: frozenset[str]) -> None:
        self.app = app
        self.allowed = allowed

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            return await self.app(scope, receive, send)
        origin = dict(scope.get("headers", ())).get(b"origin")
        if origin is None or origin_allowed(origin.decode("latin-1"), scope, self.allowed):
            return await self.app(scope, receive, send)
        text = origin.decode("latin-1")[:200]
        body = error_body("forbidden_origin", f"Origin {text!r} may not use this service: only pages of the "
                          f"server's own origin, or of an origin in PCW_ALLOWED_ORIGINS")
        payload = json.dumps(body).encode()
        headers = [(b"content-type", b"application/json"), (b"content-length", str(len(payload)).encode())]
        if scope["type"] == "http":
            await send({"type": "http.response.start", "status": 403, "headers": [*headers, (b"connection", b"close")]})
            await send({"type": "http.response.body", "body": payload})
            return
        message = await receive()  # websocket.connect
        if message.get("type") != "websocket.connect":
            return
        if "websocket.http.response" in scope.get("extensions", {}):
            await send({"type": "websocket.http.response.start", "status": 403, "headers": headers})
            await send({"type": "websocket.http.response.body", "body": payload})
        else:
            await send({"type": "websocket.close", "code": 1008, "reason": "forbidden origin"})
