"""POST /v1/allocate and POST /v1/allocate/batch (SPEC section 6)."""

from __future__ import annotations

from fastapi import APIRouter, Body, Depends

from .. import service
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
from .common import errors, get_metrics, get_pool, get_robots

router = APIRouter(tags=["allocate"])

_EXAMPLES = {
    "preset": {"summary": "preset robot, joint velocities", "value": EXAMPLE_REQUEST},
    "inline": {"summary": "inline robot, twist, min_norm", "value": {
        "robot": EXAMPLE_INLINE_ROBOT, "state": {"steering": [0, 0, 0, 0], "twist": [0.5, 0, 0]},
        "wrench": [10.0, 0.0, 0.0], "criterion": "min_norm", "backend": "clarabel"}},
    "saturated": {"summary": "a wrench beyond the limits (status saturated)", "value": {
        "robot": "paper-4pcw", "state": {"steering": [0, 0, 0, 0]}, "wrench": [1000.0, 0.0, 0.0]}},
}

# Sync endpoints: FastAPI runs them in its thread pool, so CPU-bound solves never block the event loop.


@router.post("/allocate", response_model=AllocateResponse, response_model_exclude_unset=True,
             responses=errors(401, 413, 422, 502, 503), summary="Allocate joint torques for one step")
def allocate(req: AllocateRequest = Body(openapi_examples=_EXAMPLES),
             robots: RobotCache = Depends(get_robots), pool: AllocatorPool = Depends(get_pool),
             settings: Settings = Depends(get_settings), metrics=Depends(get_metrics)) -> AllocateResponse:
    """Torques meeting the wrench within the limits at the least criterion cost. An infeasible wrench is
    not an error: the answer is the in-limit torques closest to it, `status: saturated`, with the
    `unallocated_wrench`."""
    with observing(metrics, req.backend or settings.default_backend, req.criterion or settings.default_criterion):
        resp = service.allocate_one(req, robots, pool, settings)
    if metrics is not None:
        metrics.results((resp,))
    return resp


@router.post("/allocate/batch", response_model=BatchResponse, response_model_exclude_unset=True,
             responses=errors(401, 413, 422, 502, 503), summary="Allocate many steps of one robot, in order")
def allocate_batch(req: BatchRequest, robots: RobotCache = Depends(get_robots),
                   pool: AllocatorPool = Depends(get_pool),
                   settings: Settings = Depends(get_settings), metrics=Depends(get_metrics)) -> BatchResponse:
    """Items are solved in order; each item's warm start is the previous item's torques. The result is what
    the same items posted one by one to /v1/allocate, each with the previous torques as `warm_start`, give.
    Every item is validated before any is solved."""
    with observing(metrics, req.backend or settings.default_backend, req.criterion or settings.default_criterion):
        resp = service.allocate_batch(req, robots, pool, settings)
    if metrics is not None:
        metrics.results(resp.results)
    return resp
