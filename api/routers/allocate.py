"""POST /v1/allocate and POST /v1/allocate/batch (SPEC section 6)."""

from __future__ import annotations

from fastapi import APIRouter, Body, Depends, Request

from .. import service
from ..admission import Admission
from ..metrics import observing
from ..models import (
    EXAMPLE_INLINE_ROBOT,
    EXAMPLE_REQUEST,
    AllocateRequest,
    AllocateResponse,
    BatchRequest,
    BatchResponse,
)
from ..service import AllocatorPool, RobotCache
from ..settings import Settings, get_settings
from .common import arrival, errors, get_admission, get_metrics, get_pool, get_robots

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


@router.post("/allocate", response_model=AllocateResponse, response_model_exclude_unset=True,
             responses=errors(401, 408, 413, 422, 502, 503), summary="Allocate joint torques for one step")
async def allocate(request: Request, req: AllocateRequest = Body(openapi_examples=_EXAMPLES),
                   robots: RobotCache = Depends(get_robots), pool: AllocatorPool = Depends(get_pool),
                   admission: Admission = Depends(get_admission), settings: Settings = Depends(get_settings),
                   metrics=Depends(get_metrics)) -> AllocateResponse:
    """Torques meeting the wrench within the limits at the least criterion cost. An infeasible wrench is
    not an error: the answer is the in-limit torques closest to it, `status: saturated`, with the
    `unallocated_wrench`."""
    backend = service.backend_of(req, settings)
    with observing(metrics, backend, req.criterion or settings.default_criterion, "/v1/allocate"):
        resp = await admission.run(backend, arrival(request),
                                   lambda left: service.allocate_one(req, robots, pool, settings, left))
    if metrics is not None:
        metrics.results((resp,))
    return resp


@router.post("/allocate/batch", response_model=BatchResponse, response_model_exclude_unset=True,
             responses=errors(401, 408, 413, 422, 502, 503), summary="Allocate many steps of one robot, in order")
async def allocate_batch(request: Request, req: BatchRequest, robots: RobotCache = Depends(get_robots),
                         pool: AllocatorPool = Depends(get_pool), admission: Admission = Depends(get_admission),
                         settings: Settings = Depends(get_settings), metrics=Depends(get_metrics)) -> BatchResponse:
    """Items are solved in order; each item's warm start is the previous item's torques. The result is what
    the same items posted one by one to /v1/allocate, each with the previous torques as `warm_start`, give.
    Every item is validated before any is solved."""
    backend = service.backend_of(req, settings)
    with observing(metrics, backend, req.criterion or settings.default_criterion, "/v1/allocate/batch"):
        resp = await admission.run(backend, arrival(request),
                                   lambda left: service.allocate_batch(req, robots, pool, settings, left))
    if metrics is not None:
        metrics.results(resp.results)
    return resp
