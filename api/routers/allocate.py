"""POST /v1/allocate and POST /v1/allocate/batch (docs/spec.md section 6)."""

from __future__ import annotations

import time
from collections.abc import Awaitable, Callable
from typing import Any

from fastapi import APIRouter, Body, Request
from fastapi.responses import Response
from pydantic import BaseModel
from starlette.types import Message, Scope, Send

from .. import service
from ..admission import Admission
from ..errors import ServiceError, service_response
from ..metrics import Metrics, observing
from ..models import (
    EXAMPLE_INLINE_ROBOT,
    EXAMPLE_REQUEST,
    AllocateRequest,
    AllocateResponse,
    BatchRequest,
    BatchResponse,
    validate_json,
)
from ..service import AllocatorPool, RobotCache
from ..settings import Settings
from .common import arrival, errors, token_matches

router = APIRouter(tags=["allocate"])

_EXAMPLES = {
    "preset": {"summary": "preset robot, joint velocities", "value": EXAMPLE_REQUEST},
    "inline": {"summary": "inline robot, twist, min_norm", "value": {
        "robot": EXAMPLE_INLINE_ROBOT, "state": {"steering": [0, 0, 0, 0], "twist": [0.5, 0, 0]},
        "wrench": [10.0, 0.0, 0.0], "criterion": "min_norm", "backend": "clarabel"}},
    "saturated": {"summary": "a wrench beyond the limits (status saturated)", "value": {
        "robot": "paper-4pcw", "state": {"steering": [0, 0, 0, 0]}, "wrench": [1000.0, 0.0, 0.0]}},
}

# The solves run in the backend's bounded thread pool (api/admission.py), never on the event loop; the
# request's deadline started when it arrived (stamped by the outermost middleware).
#
# What a request costs beyond its solve is kept small. The answer's JSON text is written once, from plain
# values, in the solve thread (`service.to_response`, `service.dumps`); `response_model` stays for the
# OpenAPI schema (FastAPI neither validates nor re-encodes a `Response` an endpoint returns). And a
# well-formed request does not go through FastAPI's request handling at all: `serve_fast`, called by the
# gate (api/app.py) once it has the body, validates it with the same model as FastAPI would and answers it;
# anything else (another content type, a body that is not JSON or does not validate, a token FastAPI's
# bearer check would refuse) goes on to the FastAPI route below, which answers exactly as before, with the
# same error bodies. Errors after validation are the service's own (`errors.service_response`, what its
# handler sends); an unexpected exception propagates to the server-error middleware, as from the route.
#
# The fast path parses and validates in one pass (`model_validate_json`, pydantic's JSON parser): the route
# parses with json.loads and validates the Python value. The models are strict, so both accept the same
# bodies as the same values (tests/api/test_api_serialise.py compares them, the numbers bit for bit); a
# body the one pass refuses goes to the route, which then says what is wrong (or, for a JSON text that only
# json.loads reads, such as one with a byte-order mark, answers it), so nothing is refused that the route
# would answer.


async def _answer(state: Any, req: AllocateRequest | BatchRequest, arrived: float, path: str, kind: str,
                  solve_with: Callable[..., dict], results: Callable[[dict], Any]) -> bytes:
    """The answer's JSON text: solve_with(req, robots, pool, settings, seconds left) in the backend's pool (or,
    CPU-heavy, the same in a solve process, api/processes.py: `kind` "one" or "batch" names it there), written
    once where it was solved; results(response) are the results the metrics count. A single step's own
    time_limit bounds its whole latency (api/admission.py)."""
    settings: Settings = state.settings
    robots: RobotCache = state.robots
    pool: AllocatorPool = state.pool
    admission: Admission = state.admission
    metrics: Metrics | None = state.metrics
    backend = service.backend_of(req, settings)
    criterion = req.criterion or settings.default_criterion

    def solve(left: float) -> tuple[dict, bytes]:
        resp = solve_with(req, robots, pool, settings, left)
        return resp, service.dumps(resp)

    time_limit = req.options.time_limit if kind == "one" and req.options is not None else None
    job = (kind, req) if admission.heavy(backend, criterion) else None
    with observing(metrics, backend, criterion, path):
        resp, text = await admission.run(backend, arrived, solve, time_limit=time_limit, job=job)
    if metrics is not None:
        metrics.results(results(resp))
    return text


async def _allocate(state: Any, req: AllocateRequest, arrived: float) -> bytes:
    return await _answer(state, req, arrived, "/v1/allocate", "one", service.allocate_one, lambda resp: (resp,))


async def _allocate_batch(state: Any, req: BatchRequest, arrived: float) -> bytes:
    return await _answer(state, req, arrived, "/v1/allocate/batch", "batch", service.allocate_batch,
                         lambda resp: resp["results"])


def _json(text: bytes) -> Response:
    return Response(text, media_type="application/json")


@router.post("/allocate", response_model=AllocateResponse, response_model_exclude_unset=True,
             responses=errors(401, 408, 413, 422, 502, 503), summary="Allocate joint torques for one step")
async def allocate(request: Request, req: AllocateRequest = Body(openapi_examples=_EXAMPLES)) -> Response:
    """Torques meeting the wrench within the limits at the least criterion cost. An infeasible wrench is
    not an error: the answer is the in-limit torques closest to it, `status: saturated`, with the
    `unallocated_wrench`."""
    return _json(await _allocate(request.app.state, req, arrival(request)))


@router.post("/allocate/batch", response_model=BatchResponse, response_model_exclude_unset=True,
             responses=errors(401, 408, 413, 422, 502, 503), summary="Allocate many steps of one robot, in order")
async def allocate_batch(request: Request, req: BatchRequest) -> Response:
    """Items are solved in order; each item's warm start is the previous item's torques. The result is what
    the same items posted one by one to /v1/allocate, each with the previous torques as `warm_start`, give.
    With `independent: true` the items are independent states: each result is what /v1/allocate gives the
    item alone, solved together by Allocator.step_batch where the backend has a batch solver (docs/api.md).
    Every item is validated before any is solved."""
    return _json(await _allocate_batch(request.app.state, req, arrival(request)))


# --- the fast path (see above) ------------------------------------------------------------------------------
_FAST: dict[str, tuple[type[BaseModel], Callable[[Any, Any, float], Awaitable[bytes]]]] = {
    "/v1/allocate": (AllocateRequest, _allocate),
    "/v1/allocate/batch": (BatchRequest, _allocate_batch),
}
NOT_PARSED: Any = object()


def _header(headers: list[tuple[bytes, bytes]], name: bytes) -> bytes | None:
    for key, value in headers:  # the first one, as Starlette's Headers.get
        if key == name:
            return value
    return None


def _bearer_accepts(headers: list[tuple[bytes, bytes]], token: str) -> bool:
    """What `common.require_token` (FastAPI's HTTPBearer, then the comparison) accepts, exactly."""
    raw = _header(headers, b"authorization")
    if raw is None:
        return False
    scheme, _, param = raw.decode("latin-1").partition(" ")
    credentials = param.strip()
    return bool(scheme and credentials) and scheme.lower() == "bearer" and token_matches(credentials, token)


async def serve_fast(scope: Scope, body: bytes, send: Send, data: Any = NOT_PARSED) -> bool:
    """Answer a well-formed POST /v1/allocate or /v1/allocate/batch (True), or leave it to the FastAPI
    route (False: nothing was sent). `data`: what the gate made of the body already (api/app.py's batch
    count): the validated request, or None when it did not validate."""
    route = _FAST.get(scope.get("path", ""))
    if route is None or scope.get("method") != "POST" or scope.get("root_path"):
        return False
    headers = scope.get("headers") or []
    if _header(headers, b"content-type") != b"application/json":
        return False
    app = scope.get("app")
    state = getattr(app, "state", None)
    settings = getattr(state, "settings", None)
    if settings is None or (settings.token is not None and not _bearer_accepts(headers, settings.token)):
        return False
    model, handle = route
    req = validate_json(model, body) if data is NOT_PARSED else data
    if not isinstance(req, model):
        return False
    arrived = float((scope.get("state") or {}).get("arrived") or time.monotonic())
    try:
        response: Response = _json(await handle(state, req, arrived))
    except ServiceError as e:
        response = service_response(e)
    await response(scope, _no_more_body, send)
    return True


async def _no_more_body() -> Message:
    return {"type": "http.disconnect"}
