"""What the /v1 routers share: the auth dependency, the robot cache dependency, documented errors.

The dependencies are `async def`: FastAPI runs a plain `def` dependency in its thread pool, a thread hop
per dependency per request; these only read the application's state, so they run on the event loop."""

from __future__ import annotations

import secrets
import time

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from ..admission import Admission
from ..errors import Unauthorized
from ..metrics import Metrics
from ..models import ErrorResponse
from ..service import AllocatorPool, RobotCache
from ..settings import Settings, get_settings

bearer = HTTPBearer(auto_error=False, description="required when the server sets PCW_TOKEN")


async def require_token(settings: Settings = Depends(get_settings),
                        credentials: HTTPAuthorizationCredentials | None = Depends(bearer)) -> None:
    """401 unless the server has no token or the request carries `Authorization: Bearer <token>`."""
    if settings.token is None:
        return
    if credentials is None or not token_matches(credentials.credentials, settings.token):
        raise Unauthorized()


def token_matches(given: str, token: str) -> bool:
    """Constant-time comparison of the bytes on the wire (headers are Latin-1; the token is ASCII)."""
    try:
        return secrets.compare_digest(given.encode("latin-1"), token.encode("ascii"))
    except UnicodeEncodeError:
        return False


async def get_robots(request: Request) -> RobotCache:
    """The preset robots, built once per application."""
    return request.app.state.robots


async def get_admission(request: Request) -> Admission:
    """The bounded solve pools and their queues (api/admission.py)."""
    return request.app.state.admission


def arrival(request: Request) -> float:
    """When the request arrived (time.monotonic(), stamped by the outermost middleware)."""
    return float(getattr(request.state, "arrived", None) or time.monotonic())


async def get_pool(request: Request) -> AllocatorPool:
    """The Allocators built so far, lent to one request at a time."""
    return request.app.state.pool


async def get_metrics(request: Request) -> Metrics | None:
    """The application's Metrics (api/metrics.py), or None when PCW_METRICS is off."""
    return request.app.state.metrics


def errors(*codes: int) -> dict:
    text = {401: "missing or wrong bearer token (when the server sets PCW_TOKEN)",
            408: "the request body did not arrive within PCW_BODY_TIMEOUT",
            404: "not found", 413: "request body too large (PCW_MAX_BODY_BYTES)",
            422: "malformed input; `field` names the offending field",
            502: "the backend failed on this problem; `backend` names it",
            503: "backend unavailable, solve-time cap used up, or load shed (overloaded, with Retry-After)"}
    return {c: {"model": ErrorResponse, "description": text[c]} for c in codes}
