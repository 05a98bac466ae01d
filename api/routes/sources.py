from __future__ import annotations

from fastapi import APIRouter

from api.deps import AccessDep, KeyDep, ServiceDep
from api.models import SourceInfo, SourcesPage
from schemas.sources import SOURCE_IDS

router = APIRouter(tags=["sources"])


@router.get(
    "/v1/sources", response_model=SourcesPage, summary="sources, license facts, and this key's access"
)
async def list_sources(service: ServiceDep, key: KeyDep, access: AccessDep) -> SourcesPage:
    licenses = service.index.licenses
    out = [
        SourceInfo(
            **licenses[s].model_dump(),
            access=access.can_see(s),
            reason=access.refused.get(s),
        )
        for s in SOURCE_IDS
        if s in licenses
    ]
    return SourcesPage(key_id=key.key_id, commercial=key.commercial, sources=out)
