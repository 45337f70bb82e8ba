"""GET /healthz: liveness (no auth)."""

from __future__ import annotations

from fastapi import APIRouter

import allocator
from allocator import installed_backends

from ..models import Health

router = APIRouter(tags=["health"])


@router.get("/healthz", response_model=Health, summary="Liveness")
def healthz() -> Health:
    return Health(status="ok", version=allocator.__version__, backends=installed_backends())
