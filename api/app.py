"""The FastAPI application: `api.app:app` (settings from the environment) and `create_app(settings)`."""

from __future__ import annotations

import contextlib
import json
import logging
import secrets
import time
from collections.abc import AsyncIterator

import anyio
from fastapi import Depends, FastAPI
from fastapi.middleware.cors import CORSMiddleware
from starlette.types import ASGIApp, Message, Receive, Scope, Send

import allocator

from . import errors
from .admission import Admission
from .errors import error_body
from .metrics import Metrics, MetricsMiddleware
from .models import BatchRequest, validate_json
from .origin import OriginGate
from .routers import allocate, backends, docs, explain, health, robots, stream, ui
from .routers import metrics as metrics_router
from .routers.common import require_token
from .service import AllocatorPool, RobotCache, installed_backends
from .settings import Settings

log = logging.getLogger("api")
# what the operator should see at start-up, in uvicorn's own log (configured at INFO by uvicorn; "api" is not)
startup_log = logging.getLogger("uvicorn.error")
PROCESS_START_TIMEOUT = 120.0  # s the server waits at start-up for its solve processes (their imports)

DESCRIPTION = """Energy-optimal torque allocation for robots with powered caster wheels (docs/spec.md section 6).

POST a wrench and the robot's state, get the joint torques. Choose the criterion and the backend per
request; `GET /v1/backends` lists them. Every error is JSON naming the field or the backend at fault.
The HTTP endpoints keep no per-client state: the warm start travels with the request. The WebSocket
`/v1/stream` (docs/spec.md section 8, see docs/api.md) is the stateful exception: each connection owns one
Allocator and carries its warm start from step to step.
"""


class Gate:
    """Outermost ASGI middleware: what is refused is refused before any work is done for it.

    In order: the arrival time is stamped (a request's deadline starts here); with PCW_TOKEN set, a /v1
    request without the right bearer token gets 401 before its body is read; a body over PCW_MAX_BODY_BYTES
    gets 413 (by Content-Length, or as it streams); a body that takes longer than PCW_BODY_TIMEOUT gets 408
    (no half-open upload holds a connection); a batch with more than PCW_MAX_BATCH items gets 422 before
    any item is solved (counted on the validated request, or, when the body does not validate, on one
    json.loads of it, so that a long batch is refused for its length first). Then a well-formed POST /v1/allocate or
    /v1/allocate/batch is answered by `allocate.serve_fast` (the same validation and answer as its FastAPI
    route, without FastAPI's per-request machinery); everything else goes on to FastAPI."""

    def __init__(self, app: ASGIApp, settings: Settings) -> None:
        self.app = app
        self.settings = settings

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        scope.setdefault("state", {})["arrived"] = time.monotonic()
        settings = self.settings
        headers = dict(scope.get("headers", ()))
        path = scope.get("path", "")
        if settings.token and path.startswith("/v1/") and not _bearer_ok(headers.get(b"authorization"), settings.token):
            return await _respond(send, 401, error_body("unauthorized", "missing or wrong bearer token"),
                                  [(b"www-authenticate", b"Bearer")])
        length = headers.get(b"content-length")
        if length is not None and length.isdigit() and int(length) > settings.max_body_bytes:
            return await self._too_big(send)
        chunks, size, more = [], 0, True
        with anyio.move_on_after(settings.body_timeout) as scope_timer:
            while more:
                message = await receive()
                if message["type"] == "http.disconnect":
                    return
                chunk = message.get("body", b"")
                size += len(chunk)
                if size > settings.max_body_bytes:
                    return await self._too_big(send)
                chunks.append(chunk)
                more = message.get("more_body", False)
        if scope_timer.cancelled_caught:
            return await _respond(send, 408, error_body("request_timeout", f"the request body did not arrive "
                                                        f"within {settings.body_timeout} s (PCW_BODY_TIMEOUT)"))
        body = b"".join(chunks)
        data: object = allocate.NOT_PARSED
        if path.rstrip("/") == "/v1/allocate/batch":
            count, data = _batch_items(body)
            if count is not None and count > settings.max_batch:
                return await _respond(send, 422, error_body(
                    "invalid_input", f"items: at most {settings.max_batch} items per batch, got {count}",
                    field="items", errors=[{"field": "items", "message": f"at most {settings.max_batch} items "
                                            f"per batch, got {count}"}]))
        if await allocate.serve_fast(scope, body, send, data):  # a well-formed allocation: answered here
            return
        sent = False

        async def replay() -> Message:
            nonlocal sent
            if not sent:
                sent = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()

        return await self.app(scope, replay, send)

    async def _too_big(self, send: Send) -> None:
        await _respond(send, 413, error_body("payload_too_large",
                                             f"request body larger than {self.settings.max_body_bytes} bytes"))


def _bearer_ok(header: bytes | None, token: str) -> bool:
    if not header or not header[:7].lower() == b"bearer ":
        return False
    return secrets.compare_digest(header[7:].strip(), token.encode("ascii"))


def _batch_items(body: bytes) -> tuple[int | None, BatchRequest | None]:
    """How many items a batch body holds (None when it is not a JSON object with an items list: the
    model's validation then says what is wrong), and the validated request (for the fast path, which then
    does not parse it again; None when the body does not validate: the fast path leaves it to the route)."""
    req = validate_json(BatchRequest, body)
    if req is not None:
        return len(req.items), req
    try:
        data = json.loads(body)
    except (ValueError, RecursionError):
        return None, None
    items = data.get("items") if isinstance(data, dict) else None
    return (len(items) if isinstance(items, list) else None), None


async def _respond(send: Send, status: int, body: dict, headers: list | None = None) -> None:
    payload = json.dumps(body).encode()
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(payload)).encode()),
                            (b"connection", b"close"), *(headers or [])]})
    await send({"type": "http.response.body", "body": payload})


def _document_names(app: FastAPI) -> None:
    """Put the names this server accepts into the OpenAPI schema: `backend` as an enum of the installed
    backends, the preset form of `robot` as an enum of the presets (validation stays in the endpoints, so
    that an unknown name is a 422 naming the field with the list of what exists)."""
    base = app.openapi

    def openapi():
        if app.openapi_schema is None:
            schema = base()
            comps = schema.get("components", {}).get("schemas", {})
            for model in ("AllocateRequest", "BatchRequest"):
                props = comps.get(model, {}).get("properties", {})
                for branch in props.get("backend", {}).get("anyOf", []):
                    if branch.get("type") == "string":
                        branch["enum"] = installed_backends()
                for branch in props.get("robot", {}).get("oneOf", []):
                    if branch.get("type") == "string":
                        branch["enum"] = sorted(app.state.robots.robots)
            app.openapi_schema = schema
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]  # FastAPI's documented way to extend the schema


@contextlib.asynccontextmanager
async def _lifespan(app: FastAPI) -> AsyncIterator[None]:
    """The solve processes start with the server, which answers once they are ready (so that the first
    CPU-heavy request does not wait for their imports), and stop with it."""
    processes = app.state.admission.processes
    # the compiled control steps (numba) compiled or loaded from their cache before the first request, whose
    # deadline they would otherwise spend (a fresh install's first dual request: 503 at the 10 s deadline)
    startup_log.info("loading the compiled control steps (after a fresh install numba compiles them once: about "
                     "a minute, longer on a busy machine)")
    try:
        taken = await anyio.to_thread.run_sync(allocator.warm_up)
    except Exception:  # a failing warm-up must not stop the server: the first step reports the error
        log.exception("the compiled control steps' warm-up failed; serving anyway")
    else:
        if taken:
            startup_log.info("compiled control steps ready: %s",
                             ", ".join(f"{k} {v:.2f} s" for k, v in taken.items()))
    if processes is not None and not await processes.wait_ready(PROCESS_START_TIMEOUT):
        log.warning("the solve processes were not ready within %s s; serving anyway (CPU-heavy requests wait "
                    "for them)", PROCESS_START_TIMEOUT)
    try:
        yield
    finally:
        if processes is not None:
            processes.close()


def create_app(settings: Settings | None = None) -> FastAPI:
    """A new application with these settings (default: read from the environment)."""
    settings = settings or Settings()
    # /docs and /redoc from the package's own files (api/routers/docs.py), not FastAPI's CDN pages
    app = FastAPI(title="pcw-allocator", version=allocator.__version__, description=DESCRIPTION, docs_url=None,
                  redoc_url=None, lifespan=_lifespan)
    app.state.settings = settings
    app.state.robots = RobotCache()
    app.state.pool = AllocatorPool(settings.allocator_cache)
    app.state.admission = Admission(settings)
    app.state.metrics = None
    if settings.metrics:
        app.state.metrics = Metrics(app.state.pool)
    errors.install(app)
    app.include_router(health.router)
    app.include_router(docs.router)
    app.mount(docs.PREFIX, docs.static_files(), name="docs-static")
    # the bearer scheme appears in the OpenAPI schema (and is enforced) only when a token is set
    v1 = [Depends(require_token)] if settings.token else []
    templates = [getattr(r, "path", "") for r in app.routes if isinstance(getattr(r, "path", None), str)]  # /docs
    templates += [getattr(r, "path", "") for r in health.router.routes]
    for r in (allocate.router, backends.router, robots.router, explain.router):
        app.include_router(r, prefix="/v1", dependencies=v1)
        templates += ["/v1" + getattr(route, "path", "") for route in r.routes]
    if settings.metrics:
        app.include_router(metrics_router.router, dependencies=v1)
        templates += [getattr(r, "path", "") for r in metrics_router.router.routes]
    app.include_router(stream.router)  # WebSocket /v1/stream: checks the token on its handshake itself
    app.include_router(ui.router)  # GET /ui: the page's files (no data: open, like /docs)
    templates += [getattr(r, "path", "") for r in ui.router.routes]
    app.add_middleware(Gate, settings=settings)
    allowed = settings.allowed_origin_set
    if allowed:  # pages of the listed origins may read /v1's answers too (CORS; the preflight never needs the token)
        app.add_middleware(CORSMiddleware, allow_origins=sorted(allowed - {"null"}) if "*" not in allowed else ["*"],
                           allow_methods=["GET", "POST"], allow_headers=["Authorization", "Content-Type"],
                           max_age=600)
    app.add_middleware(OriginGate, allowed=allowed)  # outside the gate: a foreign page's request does nothing
    if settings.metrics:  # added last, so outermost: it sees the gate's 401s, 408s and 413s too
        app.add_middleware(MetricsMiddleware, metrics=app.state.metrics, routes=templates)
    _document_names(app)
    if settings.default_backend not in installed_backends():
        log.warning("PCW_DEFAULT_BACKEND=%r is not installed (yet); installed: %s", settings.default_backend,
                    installed_backends())
    return app


app = create_app()
