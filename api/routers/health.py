"""GET /healthz: liveness (no auth)."""

from __future__ import annotations

from fastapi import APIRouter, Request

import allocator
from allocator import installed_backends

from ..models import Health

router = APIRouter(tags=["health"])


# async: answered on the event loop, so it never waits behind solves (they run in the backends' pools)
@router.get("/healthz", response_model=Health, summary="Liveness")
async def healthz() -> Health:
    return Health(status="ok", version=allocator.__version__, backends=installed_backends())


@router.get("/readyz", summary="Readiness: the solve pools and their queues (never waits behind a solve)")
async def readyz(request: Request) -> dict:
    admission = request.app.state.admission
    stats = admission.stats()
    full = [b for b, s in stats.items() if s["waiting"] >= admission.settings.max_queued]
    return {"ready": True, "saturated_backends": full, "pools": stats}
