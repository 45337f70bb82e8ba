"""The subprotocols of WebSocket /v1/stream: how a browser carries the bearer token.

A browser's `new WebSocket(url, protocols)` cannot set an `Authorization` header, and a token in the URL
would be written to access logs (uvicorn's records the query string). What a page can set is the
`Sec-WebSocket-Protocol` list: it offers `pcw.v1` (the protocol of docs/api.md) and
`pcw.bearer.<token in base64url, no padding>` (base64url, because a subprotocol must be an HTTP token and a
PCW_TOKEN may hold characters that are not). The server checks the token like the header's and answers
`pcw.v1`, so the token is not echoed back in the handshake's response. Kubernetes' API server carries
bearer tokens on WebSockets the same way.
"""

from __future__ import annotations

import base64
import binascii

from starlette.types import Scope

PROTOCOL = "pcw.v1"
BEARER_PREFIX = "pcw.bearer."


def offered(scope: Scope) -> list[str]:
    """The subprotocols the client offered, in its order."""
    return [str(p) for p in scope.get("subprotocols", ())]


def bearer_subprotocol(token: str) -> str:
    """The subprotocol that carries `token` (what api.client and the page's script send)."""
    return BEARER_PREFIX + base64.urlsafe_b64encode(token.encode()).decode().rstrip("=")


def bearer_token(protocols: list[str]) -> bytes | None:
    """The token of the first `pcw.bearer.` subprotocol offered (its bytes), or None."""
    for p in protocols:
        if p.startswith(BEARER_PREFIX):
            text = p[len(BEARER_PREFIX):]
            try:
                return base64.urlsafe_b64decode(text + "=" * (-len(text) % 4))
            except (binascii.Error, ValueError):
                return None
    return None


def chosen(protocols: list[str]) -> str | None:
    """The subprotocol the server answers with: `pcw.v1` when offered (never a bearer one), else none."""
    return PROTOCOL if PROTOCOL in protocols else None
