"""The app factory: `create_app(settings)` returns the FastAPI application of the query API."""

from __future__ import annotations

from fastapi import Depends, FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse

from api.deps import reject_unknown_query
from api.models import ErrorBody
from api.query import QueryError
from api.routes import clips, health, joints, sources
from api.service import Service
from api.settings import ApiSettings

_ERRORS = {
    401: {"model": ErrorBody, "description": "missing, unknown or revoked key"},
    422: {"model": ErrorBody, "description": "invalid input"},
}


def create_app(settings: ApiSettings | None = None) -> FastAPI:
    settings = settings or ApiSettings()
    app = FastAPI(
        title="OpenEgo query API",
        version="1.0",
        description="Clips of six egocentric hand datasets with per-source license gating. "
        "Send your key in `X-API-Key`.",
        dependencies=[Depends(reject_unknown_query)],
    )
    app.state.service = Service(settings)

    @app.exception_handler(QueryError)
    async def _query_error(_: Request, exc: QueryError) -> JSONResponse:
        detail = [{"loc": ["query", exc.field], "msg": exc.message, "type": "value_error"}]
        return JSONResponse({"detail": detail}, status_code=422)

    @app.exception_handler(RequestValidationError)
    async def _validation_error(_: Request, exc: RequestValidationError) -> JSONResponse:
        # Keep the messages, drop echoed input: it may be huge or not JSON-encodable.
        detail = [
            {"loc": list(e.get("loc", ())), "msg": e.get("msg", ""), "type": e.get("type", "")}
            for e in exc.errors()
        ]
        return JSONResponse({"detail": detail}, status_code=422)

    app.include_router(health.router)
    app.include_router(sources.router, responses=_ERRORS)
    app.include_router(clips.router, responses=_ERRORS)
    app.include_router(joints.router, responses=_ERRORS)
    return app
