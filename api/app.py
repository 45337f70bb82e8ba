"""The FastAPI application: `api.app:app` (settings from the environment) and `create_app(settings)`."""

from __future__ import annotations

import json
import logging

from fastapi import Depends, FastAPI
from starlette.types import ASGIApp, Receive, Scope, Send

import allocator

from . import errors
from .errors import error_body
from .metrics import Metrics, MetricsMiddleware
from .routers import allocate, backends, health, robots
from .routers import metrics as metrics_router
from .routers.common import require_token
from .service import AllocatorPool, RobotCache, installed_backends
from .settings import Settings

log = logging.getLogger("api")

DESCRIPTION = """Energy-optimal torque allocation for robots with powered caster wheels (SPEC section 6).

POST a wrench and the robot's state, get the joint torques. Choose the criterion and the backend per
request; `GET /v1/backends` lists them. Every error is JSON naming the field or the backend at fault.
The service keeps no per-client state: the warm start travels with the request.
"""


class BodyLimit:
    """ASGI middleware: 413 for request bodies over `max_bytes` (by Content-Length or as they stream)."""

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        for key, value in scope.get("headers", ()):
            if key == b"content-length":
                try:
                    too_big = int(value) > self.max_bytes
                except ValueError:
                    too_big = False
                if too_big:
                    return await self._reject(send)
        # read the body up to the limit, then replay it to the application
        chunks, size, more = [], 0, True
        while more:
            message = await receive()
            if message["type"] == "http.disconnect":
                return
            chunk = message.get("body", b"")
            size += len(chunk)
            if size > self.max_bytes:
                return await self._reject(send)
            chunks.append(chunk)
            more = message.get("more_body", False)
        body = b"".join(chunks)
        sent = False

        async def replay():
            nonlocal sent
            if not sent:
                sent = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()

        return await self.app(scope, replay, send)

    async def _reject(self, send):
        payload = json.dumps(error_body("payload_too_large",
                                        f"request body larger than {self.max_bytes} bytes")).encode()
        await send({"type": "http.response.start", "status": 413,
                    "headers": [(b"content-type", b"application/json"),
                                (b"content-length", str(len(payload)).encode()),
                                (b"connection", b"close")]})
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


def create_app(settings: Settings | None = None) -> FastAPI:
    """A new application with these settings (default: read from the environment)."""
    settings = settings or Settings()
    app = FastAPI(title="pcw-allocator", version=allocator.__version__, description=DESCRIPTION)
    app.state.settings = settings
    app.state.robots = RobotCache()
    app.state.pool = AllocatorPool(settings.allocator_cache)
    app.state.metrics = None
    if settings.metrics:
        app.state.metrics = Metrics(app.state.pool)
    errors.install(app)
    app.include_router(health.router)
    # the bearer scheme appears in the OpenAPI schema (and is enforced) only when a token is set
    v1 = [Depends(require_token)] if settings.token else []
    templates = [getattr(r, "path", "") for r in app.routes if isinstance(getattr(r, "path", None), str)]  # /docs
    templates += [getattr(r, "path", "") for r in health.router.routes]
    for r in (allocate.router, backends.router, robots.router):
        app.include_router(r, prefix="/v1", dependencies=v1)
        templates += ["/v1" + getattr(route, "path", "") for route in r.routes]
    if settings.metrics:
        app.include_router(metrics_router.router, dependencies=v1)
        templates += [getattr(r, "path", "") for r in metrics_router.router.routes]
    app.add_middleware(BodyLimit, max_bytes=settings.max_body_bytes)
    if settings.metrics:  # added last, so outermost: it sees the body limit's 413s too
        app.add_middleware(MetricsMiddleware, metrics=app.state.metrics, routes=templates)
    _document_names(app)
    if settings.default_backend not in installed_backends():
        log.warning("PCW_DEFAULT_BACKEND=%r is not installed (yet); installed: %s", settings.default_backend,
                    installed_backends())
    return app


app = create_app()
