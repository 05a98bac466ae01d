"""ASGI middleware: header-count limit, no-store caching headers, the worker header, the access log.

`X-OpenEgo-Worker` is a random id of the server process that answered (not its pid): with
`openego serve --workers N` it tells which worker served a request, and nothing else.

One log line per request on the `openego.api.access` logger: key id (never the key), method,
route template (never the raw path or query, which carry client input), status and duration.
"""

from __future__ import annotations

import logging
import time

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from api.deps import LOG_SCOPE
from api.workers import worker_tag

log = logging.getLogger("openego.api.access")


class AccessLog:
    def __init__(self, app: ASGIApp, *, max_headers: int = 100) -> None:
        self.app = app
        self.max_headers = max_headers

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        t0 = time.perf_counter()
        info: dict = {}
        scope[LOG_SCOPE] = info
        status = [0]

        async def send_wrapped(message: Message) -> None:
            if message["type"] == "http.response.start":
                status[0] = message["status"]
                headers = list(message.get("headers", []))
                headers.append((b"cache-control", b"no-store"))
                headers.append((b"vary", b"Accept, X-API-Key"))
                headers.append((b"x-openego-worker", worker_tag().encode()))
                message = {**message, "headers": headers}
            await send(message)

        try:
            if len(scope.get("headers", ())) > self.max_headers:
                await _send_431(send_wrapped, self.max_headers)
            else:
                await self.app(scope, receive, send_wrapped)
        finally:
            route = scope.get("route")
            path = getattr(route, "path", None) or "-"
            log.info(
                "key=%s %s %s %d %.1fms",
                info.get("key_id", "-"),
                scope.get("method", "-"),
                path,
                status[0] or 500,
                (time.perf_counter() - t0) * 1000,
            )


async def _send_431(send: Send, limit: int) -> None:
    body = b'{"detail":"too many header lines (at most %d)"}' % limit
    await send(
        {
            "type": "http.response.start",
            "status": 431,
            "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())],
        }
    )
    await send({"type": "http.response.body", "body": body})
