from __future__ import annotations

from fastapi import APIRouter

from api.deps import ServiceDep
from api.models import Health

router = APIRouter(tags=["health"])


@router.get("/healthz", response_model=Health, summary="liveness (no key needed)")
async def healthz(service: ServiceDep) -> Health:
    return Health(status="ok", index=service.index.fingerprint)
