"""`openego serve --workers N`: N server processes over one socket and one built index.

The parent builds what the workers map (the clip index, the serving frames, the cursor secret)
once, before any worker starts, then hands the listening socket to uvicorn's process supervisor,
which spawns the workers, replaces one that dies, and stops them all on SIGTERM or SIGINT. Each
worker builds its app with `worker_app` from the parent's settings (carried in the pickled uvicorn
config: api.server.ApiConfig), and finds the index already there: N processes map the same
files (the page cache holds them once).
Later rebuilds take a file lock (api/locks.py): the first worker to notice a changed warehouse
builds, the others wait for it and map the result.
"""

from __future__ import annotations

import logging
import os
import secrets
import sys

from fastapi import FastAPI

from api.settings import ApiSettings

_LOGGERS = ("openego.api.access", "openego.api.http", "openego.api")


def setup_logging() -> None:
    """The access log and the server's messages on stderr, each line naming its process."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(asctime)s [%(process)d] %(name)s %(message)s"))
    for name in _LOGGERS:
        logger = logging.getLogger(name)
        logger.handlers = [handler]
        logger.setLevel(logging.INFO)
        logger.propagate = False


def prepare(settings: ApiSettings) -> None:
    """Build, once, in the parent, everything the workers would otherwise each build."""
    from api.cursors import load_or_create_secret
    from api.frames import build_serving_frames, sources_with_frames
    from api.index_build import build_index
    from api.service import make_private

    api_dir = make_private(settings.data_dir)
    if settings.cursor_secret is None:
        load_or_create_secret(api_dir / "server_secret")
    build_index(settings.data_dir, memory_limit=settings.duckdb_memory_limit)
    for source in sources_with_frames(settings.data_dir):
        build_serving_frames(settings.data_dir, source)


def worker_app() -> FastAPI:
    """The app factory each worker process calls (uvicorn `factory=True`)."""
    from uvicorn.config import STARTUP_FAILURE

    from api.main import create_app
    from api.server import worker_settings

    setup_logging()
    try:
        return create_app(worker_settings())
    except Exception:
        # uvicorn's supervisor would replace a worker dying of any other code, forever; this
        # code makes it stop the server instead (the app would fail the same way every time).
        logging.getLogger("openego.api").exception("worker %d could not build the app", os.getpid())
        sys.exit(STARTUP_FAILURE)


def serve(settings: ApiSettings) -> None:
    """Serve with `settings.workers` processes (blocks until SIGTERM/SIGINT)."""
    import uvicorn
    from uvicorn.config import STARTUP_FAILURE
    from uvicorn.supervisors import Multiprocess

    from api.server import uvicorn_config

    setup_logging()
    if settings.workers == 1:
        from api.main import create_app

        uvicorn.Server(uvicorn_config(create_app(settings), settings)).run()
        return
    prepare(settings)
    config = uvicorn_config(f"{__name__}:worker_app", settings, workers=settings.workers)
    sock = config.bind_socket()
    supervisor = Multiprocess(config, sockets=[sock])
    try:
        supervisor.run()
    finally:
        sock.close()
    if any(p.exitcode == STARTUP_FAILURE for p in supervisor.processes):
        raise SystemExit("error: a worker process could not start the API (its error is logged above)")


def worker_tag() -> str:
    """An opaque id of this process for the `X-OpenEgo-Worker` header (not its pid)."""
    pid = os.getpid()
    if _TAG.get("pid") != pid:
        _TAG.update(pid=pid, tag=secrets.token_hex(4))
    return str(_TAG["tag"])


_TAG: dict[str, object] = {}
