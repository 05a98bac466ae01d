"""Typed FastAPI dependencies: the service, the caller's key, and what it may see.

All are `async def` although they do not await: each sync dependency would cost a thread-pool
round trip per request, more than the work itself (a SQLite lookup by hash).
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, HTTPException, Request, Security
from fastapi.exceptions import RequestValidationError
from fastapi.security import APIKeyHeader

from api.gating import Access, access_for_key
from api.keys import ApiKey
from api.service import Service

api_key_header = APIKeyHeader(
    name="X-API-Key", auto_error=False, description="a key from `openego keys create`"
)


async def get_service(request: Request) -> Service:
    return request.app.state.service


ServiceDep = Annotated[Service, Depends(get_service)]


async def get_key(service: ServiceDep, key: Annotated[str | None, Security(api_key_header)]) -> ApiKey:
    if not key:
        raise HTTPException(401, "missing X-API-Key header", headers={"WWW-Authenticate": "X-API-Key"})
    found = service.keys.authenticate(key)
    if found is None:
        raise HTTPException(401, "unknown or revoked API key", headers={"WWW-Authenticate": "X-API-Key"})
    return found


KeyDep = Annotated[ApiKey, Depends(get_key)]


async def get_access(service: ServiceDep, key: KeyDep) -> Access:
    return access_for_key(key, service.index.licenses)


AccessDep = Annotated[Access, Depends(get_access)]


def _query_names(dependant) -> list[str]:
    names = [p.alias for p in dependant.query_params]
    for sub in dependant.dependencies:
        names += _query_names(sub)
    return names


async def reject_unknown_query(request: Request) -> None:
    """422 for a query parameter the route does not take: a typo must not silently widen a query."""
    route = request.scope.get("route")
    dependant = getattr(route, "dependant", None)
    if dependant is None:
        return
    allowed = set(_query_names(dependant))
    unknown = sorted(set(request.query_params.keys()) - allowed)
    if unknown:
        detail = [
            {
                "loc": ["query", name],
                "msg": f"unknown query parameter; expected one of {sorted(allowed)}",
                "type": "extra_forbidden",
            }
            for name in unknown
        ]
        raise RequestValidationError(detail)
