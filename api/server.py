"""The uvicorn configuration the API is served with (by `openego serve` and by the tests)."""

from __future__ import annotations

import uvicorn
from fastapi import FastAPI

from api.settings import ApiSettings


def uvicorn_config(app: FastAPI, settings: ApiSettings, *, port: int | None = None) -> uvicorn.Config:
    return uvicorn.Config(
        app,
        host=settings.host,
        port=settings.port if port is None else port,
        log_level="warning",
        # uvicorn's 5 s default races clients that reuse a connection: when the event loop is
        # busy for a few seconds, the idle timer fires before the waiting request is read and
        # the client gets a reset (seen under CI load). Keep idle connections longer than a
        # load balancer's idle timeout (60 s on AWS ALB) so the server is never the one to drop.
        timeout_keep_alive=settings.keep_alive_s,
    )
