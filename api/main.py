"""The app factory: `create_app(settings)` returns the FastAPI application of the query API."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from typing import Any

from fastapi import Depends, FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import HTMLResponse, JSONResponse
from fastapi.staticfiles import StaticFiles

from api.accesslog import AccessLog
from api.deps import check_query
from api.index import QueryDeadline
from api.limits import TooManyRequests
from api.models import ErrorBody
from api.query import QueryError
from api.routes import clips, health, joints, sources, viewer
from api.service import Service
from api.settings import ApiSettings

_ERRORS: dict[int | str, dict[str, Any]] = {
    401: {"model": ErrorBody, "description": "missing, unknown or revoked key"},
    422: {"model": ErrorBody, "description": "invalid input"},
    429: {"model": ErrorBody, "description": "this key's request rate or concurrency is used up"},
    503: {"model": ErrorBody, "description": "the query ran past its time budget"},
}
_SWAGGER_FILES = ("swagger-ui-bundle.js", "swagger-ui.css")
_NO_ASSETS_PAGE = """<!doctype html><html><head><meta charset="utf-8"><title>OpenEgo query API</title></head>
<body><h1>OpenEgo query API</h1><p>The API description is <a href="/openapi.json">/openapi.json</a>.
Swagger UI is served from local files only; install the <code>swagger-ui-bundle</code> package or set
<code>OPENEGO_API_DOCS_ASSETS_DIR</code> to a folder with <code>swagger-ui-bundle.js</code> and
<code>swagger-ui.css</code> to get it here.</p></body></html>"""


def swagger_assets(settings: ApiSettings) -> Path | None:
    """A local folder with Swagger UI's files: the setting, else the swagger-ui-bundle package."""
    candidates = [settings.docs_assets_dir] if settings.docs_assets_dir is not None else []
    if importlib.util.find_spec("swagger_ui_bundle") is not None:
        import swagger_ui_bundle  # PyPI swagger-ui-bundle: Swagger UI's dist files, vendored

        candidates.append(Path(str(swagger_ui_bundle.swagger_ui_path)))
    for c in candidates:
        if c is not None and all((c / f).is_file() for f in _SWAGGER_FILES):
            return c
    return None


def create_app(settings: ApiSettings | None = None) -> FastAPI:
    settings = settings or ApiSettings()
    app = FastAPI(
        title="OpenEgo query API",
        version="1.0",
        description="Clips of six egocentric hand datasets with per-source license gating. "
        "Send your key in `X-API-Key`.",
        docs_url=None,  # below, from local files only
        redoc_url=None,
        redirect_slashes=False,  # no redirect built from the client's Host header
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

    @app.exception_handler(TooManyRequests)
    async def _too_many(_: Request, exc: TooManyRequests) -> JSONResponse:
        return JSONResponse(
            {"detail": f"{exc.why} reached; retry in {exc.retry_after_s} s"},
            status_code=429,
            headers={"Retry-After": str(exc.retry_after_s)},
        )

    @app.exception_handler(QueryDeadline)
    async def _deadline(_: Request, exc: QueryDeadline) -> JSONResponse:
        return JSONResponse(
            {
                "detail": f"the query took longer than its budget of {settings.query_deadline_s:g} s; narrow it"
            },
            status_code=503,
            headers={"Retry-After": "1"},
        )

    assets = swagger_assets(settings)
    if assets is not None:
        app.mount("/docs-assets", StaticFiles(directory=assets), name="docs-assets")

    @app.get("/docs", include_in_schema=False)
    async def _docs() -> HTMLResponse:
        """Swagger UI from local files only (never a CDN); without them, a plain local page."""
        if assets is None:
            return HTMLResponse(_NO_ASSETS_PAGE)
        return get_swagger_ui_html(
            openapi_url=app.openapi_url or "/openapi.json",
            title=app.title,
            swagger_js_url="/docs-assets/swagger-ui-bundle.js",
            swagger_css_url="/docs-assets/swagger-ui.css",
            swagger_favicon_url="/docs-assets/favicon-32x32.png",
        )

    app.include_router(health.router, dependencies=[Depends(check_query)])
    app.include_router(sources.router, responses=_ERRORS)
    app.include_router(clips.router, responses=_ERRORS)
    app.include_router(joints.router, responses=_ERRORS)
    app.include_router(viewer.router, responses=_ERRORS)
    app.add_middleware(AccessLog, max_headers=settings.max_headers)
    return app
