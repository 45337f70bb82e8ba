"""Errors of the service and their JSON form (api.models.ErrorResponse). Every error the service returns,
including FastAPI's own validation errors and Starlette's 404/405, goes through these handlers, so every
error body has the same shape and names the field or the backend at fault."""

from __future__ import annotations

import logging
import re

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from .models import ErrorResponse

log = logging.getLogger("api")


class ServiceError(Exception):
    """An error with its HTTP status and JSON body."""

    status_code = 400
    kind = "error"

    def __init__(self, message: str, *, field: str | None = None, backend: str | None = None,
                 item: int | None = None, errors: list[dict] | None = None, headers: dict | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.field = field
        self.backend = backend
        self.item = item
        self.errors = errors
        self.headers = headers

    def body(self) -> dict:
        return error_body(self.kind, self.message, field=self.field, backend=self.backend, item=self.item,
                          errors=self.errors)


class InputError(ServiceError):
    """Malformed input (422); `field` is the dotted path of the field in the request body."""

    status_code = 422
    kind = "invalid_input"

    def __init__(self, field: str, message: str, *, item: int | None = None) -> None:
        super().__init__(f"{field}: {message}", field=field, item=item,
                         errors=[{"field": field, "message": message}])


class Unauthorized(ServiceError):
    status_code = 401
    kind = "unauthorized"

    def __init__(self, message: str = "missing or wrong bearer token") -> None:
        super().__init__(message, headers={"WWW-Authenticate": "Bearer"})


class BackendError(ServiceError):
    """A backend failed on a valid problem (502), naming the backend."""

    status_code = 502
    kind = "backend_failure"

    def __init__(self, backend: str, message: str, *, item: int | None = None) -> None:
        super().__init__(f"backend {backend!r} failed: {message}", backend=backend, item=item)


class BackendUnavailable(BackendError):
    """A backend that cannot be loaded here (503)."""

    status_code = 503
    kind = "backend_unavailable"


class TimeLimitError(ServiceError):
    """The request used up its solve-time cap (503)."""

    status_code = 503
    kind = "time_limit"


class Overloaded(ServiceError):
    """Load shed: the backend's solve threads are busy and its queue is full, or the request's deadline
    passed while it waited (503 with Retry-After)."""

    status_code = 503
    kind = "overloaded"

    def __init__(self, message: str, *, backend: str | None = None, retry_after: int = 1) -> None:
        super().__init__(message, backend=backend, headers={"Retry-After": str(int(retry_after))})


class RequestTimeout(ServiceError):
    """The request body did not arrive in time (408)."""

    status_code = 408
    kind = "request_timeout"


def error_body(kind: str, message: str, **extra) -> dict:
    return ErrorResponse(error=kind, message=message, **extra).model_dump(exclude_none=True)


def field_path(loc) -> str:
    """('body', 'robot', 'inline', 'wheels', 0, 'radius') -> 'robot.wheels[0].radius'."""
    parts = list(loc)
    if parts and parts[0] in ("body", "query", "path", "header"):
        parts = parts[1:] or parts[:1]
    out = ""
    prev = None
    for p in parts:
        if prev == "robot" and p in ("preset", "inline"):  # the tag of the robot union
            continue
        if isinstance(p, int):
            out += f"[{p}]"
        else:
            out += ("." if out else "") + str(p)
        prev = p
    return out or "body"


# pydantic's bound errors -> the Python API's wording ("must be > 0 m, got -0.06"), with the field's unit
BOUNDS = {"greater_than": ("gt", ">"), "greater_than_equal": ("ge", ">="), "less_than": ("lt", "<"),
          "less_than_equal": ("le", "<=")}
# the unit of a field, by its last name (docs/spec.md section 10 has every field's)
UNITS = {"x": "m", "y": "m", "radius": "m", "offset": "m", "com": "m", "com_height": "m", "mass": "kg",
         "inertia": "kg m^2", "rolling_inertia": "kg m^2", "steering_inertia": "kg m^2", "axle_inertia": "kg m^2",
         "yaw_inertia": "kg m^2", "steering": "rad", "joint_velocity": "rad/s",
         "rolling_torque": "N m", "steering_torque": "N m", "lower": "N m", "upper": "N m", "wrench": "N, N, N m",
         "delta": "N m", "time_limit": "s", "warm_start": "N m", "viscous": "s/m"}


def bound_message(e: dict, field: str) -> str | None:
    """'must be >= 0.0001 m, got -0.06' for a bound error of pydantic (None for other errors)."""
    kind = BOUNDS.get(str(e.get("type")))
    if kind is None or kind[0] not in (e.get("ctx") or {}):
        return None
    name = re.sub(r"\[\d+\]$", "", field).rsplit(".", 1)[-1]
    unit = "kg m^2" if ".rotor." in field else UNITS.get(name)  # rotor.rolling / rotor.steering: inertias
    unit = f" {unit}" if unit and "," not in unit else ""
    return f"must be {kind[1]} {e['ctx'][kind[0]]:g}{unit}, got {e.get('input')!r}"


def validation_body(errs) -> dict:
    """The invalid_input body of pydantic's validation errors (FastAPI's request validation and the
    stream's messages): every error with the dotted field path, the first one as the message."""
    errors = []
    for e in errs:
        f = field_path(e.get("loc", ()))
        msg = bound_message(e, f) or str(e.get("msg", "invalid"))
        if e.get("type") == "json_invalid":
            f, msg = "body", "is not valid JSON: " + str(e.get("ctx", {}).get("error", msg))
        errors.append({"field": f, "message": msg})
    if not errors:
        errors = [{"field": "body", "message": "invalid request"}]
    first = errors[0]
    return error_body("invalid_input", f"{first['field']}: {first['message']}", field=first["field"],
                      errors=errors)


def service_response(exc: ServiceError) -> JSONResponse:
    """The response to a ServiceError (the handler's, and the allocation endpoints' fast path's)."""
    return JSONResponse(exc.body(), status_code=exc.status_code, headers=exc.headers)


def install(app: FastAPI) -> None:
    """Register the handlers on the application."""

    @app.exception_handler(ServiceError)
    async def _service(request: Request, exc: ServiceError):
        return service_response(exc)

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError):
        return JSONResponse(validation_body(exc.errors()), status_code=422)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException):
        if exc.status_code == 400:  # FastAPI: a body it cannot decode (not UTF-8, nested too deep) is malformed input
            msg = f"body: {exc.detail} (not a JSON document this service can read)"
            return JSONResponse(error_body("invalid_input", msg, field="body",
                                           errors=[{"field": "body", "message": str(exc.detail)}]),
                                status_code=422)
        kind = {404: "not_found", 401: "unauthorized", 413: "payload_too_large"}.get(exc.status_code,
                                                                                  "http_error")
        return JSONResponse(error_body(kind, str(exc.detail)), status_code=exc.status_code,
                            headers=getattr(exc, "headers", None))

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception):
        # A bug of ours: logged with its traceback; the client gets a JSON 500 that leaks nothing of it.
        log.exception("unexpected error on %s %s", request.method, request.url.path)
        return JSONResponse(error_body("internal_error", "internal error; please report it"), status_code=500)
