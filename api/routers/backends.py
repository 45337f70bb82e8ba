"""GET /v1/backends: every backend the registry knows, installed or not, and what it solves."""

from __future__ import annotations

from fastapi import APIRouter, Depends

from allocator import backend_specs
from allocator.backends import BackendSpec, backend_install_advice, backend_installed

from ..models import BackendInfo, BackendsResponse, MissingPackage
from ..settings import Settings, get_settings
from .common import errors

router = APIRouter(tags=["backends"])


def _missing(spec: BackendSpec) -> MissingPackage | None:
    advice = backend_install_advice(spec)
    if advice is None:
        return None
    return MissingPackage(package=advice.package, extra=advice.extra, install=advice.command)


@router.get("/backends", response_model=BackendsResponse, responses=errors(401),
            summary="Backends and the criteria they solve")
def list_backends(settings: Settings = Depends(get_settings)) -> BackendsResponse:
    specs = backend_specs(include_missing=True)
    items = [BackendInfo(name=s.name, installed=backend_installed(s), criteria=sorted(s.criteria),
                         exact=s.exact, local_only=sorted({"paper"} & set(s.criteria)),
                         description=s.description, missing=_missing(s))
             for s in sorted(specs.values(), key=lambda s: s.name)]
    return BackendsResponse(default_backend=settings.default_backend,
                            default_criterion=settings.default_criterion, backends=items)
