"""The uvicorn configuration the API is served with (by `openego serve` and by the tests).

HTTP limits (docs/api.md, "Security model"): the h11 parser with a bounded request head
(`max_header_bytes`; beyond it, 400 and close), a head deadline (`header_timeout_s`: a new
connection, or a request once its first byte arrived, must deliver its whole head in time, else
the connection is closed: no slowloris), idle keep-alive `keep_alive_s`, at most
`max_connections` connections and running requests (beyond, 503; per worker process), and no
`server` header.
"""

from __future__ import annotations

import asyncio
import logging

import h11
import uvicorn
from fastapi import FastAPI
from uvicorn.protocols.http.h11_impl import H11Protocol

from api.settings import ApiSettings

log = logging.getLogger("openego.api.http")


class GuardedH11Protocol(H11Protocol):
    """uvicorn's h11 protocol plus a deadline for each request head.

    uvicorn arms no timer before a connection's first request, and its keep-alive timer is
    cancelled by the first byte of the next one, so a client sending a head slowly (or not at
    all) holds the connection forever. Here a timer runs from connection start, and from the
    first byte of every later request, until the head is complete.
    """

    header_timeout_s: float = 10.0

    def __init__(self, config: uvicorn.Config, *args, **kwargs) -> None:
        super().__init__(config, *args, **kwargs)
        # From the config, not the class: a class made per setting could not be pickled into the
        # worker processes of `--workers N`.
        self.header_timeout_s = getattr(config, "header_timeout_s", type(self).header_timeout_s)

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        self._head_timer: asyncio.TimerHandle | None = None
        super().connection_made(transport)
        self._arm_head_timer()

    def _arm_head_timer(self) -> None:
        if self._head_timer is None:
            self._head_timer = self.loop.call_later(self.header_timeout_s, self._head_timeout)

    def _cancel_head_timer(self) -> None:
        if self._head_timer is not None:
            self._head_timer.cancel()
            self._head_timer = None

    def _head_timeout(self) -> None:
        self._head_timer = None
        if self.conn.their_state is h11.IDLE and not self.transport.is_closing():
            log.info(
                "closing a connection whose request head did not arrive in %.0f s", self.header_timeout_s
            )
            self.transport.close()

    def data_received(self, data: bytes) -> None:
        if self.conn.their_state is h11.IDLE:
            self._arm_head_timer()  # a new request head starts (or continues)
        super().data_received(data)

    def on_response_complete(self) -> None:
        self._cancel_head_timer()  # the next head gets its own deadline from its first byte
        super().on_response_complete()

    def connection_lost(self, exc: Exception | None) -> None:
        self._cancel_head_timer()
        super().connection_lost(exc)


class ApiConfig(uvicorn.Config):
    """uvicorn's configuration plus the request-head deadline (read by GuardedH11Protocol) and,
    for worker processes, the API settings: uvicorn pickles the config into each worker, whose
    app factory (api.workers.worker_app) then reads them with `worker_settings()`."""

    def __init__(
        self,
        app: FastAPI | str,
        *,
        header_timeout_s: float,
        api_settings: ApiSettings | None = None,
        **kwargs,
    ) -> None:
        super().__init__(app, **kwargs)
        self.header_timeout_s = header_timeout_s
        self.api_settings = api_settings

    def load(self) -> None:
        if self.api_settings is not None:
            _WORKER_SETTINGS[:] = [self.api_settings]  # before the factory runs (in super().load)
        super().load()


_WORKER_SETTINGS: list[ApiSettings] = []


def worker_settings() -> ApiSettings:
    """The settings of this worker process (set when uvicorn loads its config)."""
    if not _WORKER_SETTINGS:
        raise RuntimeError("no worker settings: the app factory runs only under `openego serve --workers`")
    return _WORKER_SETTINGS[0]


def uvicorn_config(
    app: FastAPI | str, settings: ApiSettings, *, port: int | None = None, workers: int = 1
) -> ApiConfig:
    """The server's configuration; with `workers` > 1, `app` is the import string of an app
    factory (each worker process builds its own app; see api/workers.py)."""
    return ApiConfig(
        app,
        header_timeout_s=settings.header_timeout_s,
        api_settings=settings if isinstance(app, str) else None,
        factory=isinstance(app, str),
        workers=workers,
        host=settings.host,
        port=settings.port if port is None else port,
        log_level="warning",
        access_log=False,  # ours (api.accesslog) names the key id and the route, never the query
        http=GuardedH11Protocol,
        h11_max_incomplete_event_size=settings.max_header_bytes,
        limit_concurrency=settings.max_connections,
        server_header=False,
        # uvicorn's 5 s default races clients that reuse a connection: when the event loop is
        # busy for a few seconds, the idle timer fires before the waiting request is read and
        # the client gets a reset (seen under CI load). Keep idle connections longer than a
        # load balancer's idle timeout (60 s on AWS ALB) so the server is never the one to drop.
        timeout_keep_alive=settings.keep_alive_s,
    )
