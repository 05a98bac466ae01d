"""The running server's state: settings, key store, current index and frame store.

Index and frame cache are rebuilt in the background when the warehouse files change (checked at
most every `index_check_interval_s`); requests keep using the previous ones until the new ones
are ready, then switch.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from pathlib import Path

import anyio

from api.cursors import CursorCodec, load_or_create_secret
from api.frames import ServingFrames, frames_fingerprint, source_files, sources_with_frames
from api.index import ClipIndex
from api.index_build import build_index, warehouse_fingerprint
from api.keys import KeyStore
from api.limits import InFlight, RateLimiter, SharedRateLimiter
from api.settings import ApiSettings

log = logging.getLogger("openego.api")


def make_private(data_dir: Path) -> Path:
    """<data-dir>/api (keys, secret, index and frame caches): owner only (0700)."""
    d = Path(data_dir) / "api"
    d.mkdir(parents=True, exist_ok=True)
    os.chmod(d, 0o700)
    return d


def current_frames_fingerprint(data_dir: Path) -> str:
    return "|".join(
        f"{s}:{frames_fingerprint(data_dir, source_files(data_dir, s))}"
        for s in sources_with_frames(data_dir)
    )


class Service:
    def __init__(self, settings: ApiSettings):
        self.settings = settings
        self.data_dir = Path(settings.data_dir)
        api_dir = make_private(self.data_dir)
        self.keys = KeyStore.for_data_dir(self.data_dir)
        secret = settings.cursor_secret
        self.cursors = CursorCodec(
            secret.get_secret_value().encode()
            if secret is not None
            else load_or_create_secret(api_dir / "server_secret")
        )
        self.rate: RateLimiter | SharedRateLimiter = (
            SharedRateLimiter(api_dir / "rate_limits.sqlite", settings.rate_per_s, settings.rate_burst)
            if settings.workers > 1  # one budget per key across the worker processes
            else RateLimiter(settings.rate_per_s, settings.rate_burst)
        )
        self.in_flight = InFlight(settings.max_in_flight_per_key)
        self._limiter: anyio.CapacityLimiter | None = None
        self._index = self._open_index(build_index(self.data_dir, memory_limit=settings.duckdb_memory_limit))
        self._frames = ServingFrames(self.data_dir)
        self._last_check = time.monotonic()
        self._rebuilding = threading.Lock()

    def _open_index(self, path: Path) -> ClipIndex:
        s = self.settings
        return ClipIndex(path, memory_limit=s.duckdb_memory_limit, threads=s.duckdb_threads)

    def _rebuild(self, index: bool, frames: bool) -> None:
        try:
            if index:
                path = build_index(self.data_dir, memory_limit=self.settings.duckdb_memory_limit)
                self._index = self._open_index(path)
                log.info("serving index %s", path.name)
            if frames:
                self._frames = ServingFrames(self.data_dir)
        except Exception:  # keep serving the previous state; the next check retries
            log.exception("rebuild failed; still serving %s", self._index.path.name)
        finally:
            self._rebuilding.release()

    def _maybe_refresh(self) -> None:
        now = time.monotonic()
        if now - self._last_check < self.settings.index_check_interval_s:
            return
        self._last_check = now
        index = warehouse_fingerprint(self.data_dir) != self._index.fingerprint
        frames = current_frames_fingerprint(self.data_dir) != self._frames.fingerprint
        if (index or frames) and self._rebuilding.acquire(blocking=False):
            threading.Thread(target=self._rebuild, args=(index, frames), name="rebuild", daemon=True).start()

    @property
    def limiter(self) -> anyio.CapacityLimiter:
        """The worker threads for query work (made in the server's event loop, on first use)."""
        if self._limiter is None:
            self._limiter = anyio.CapacityLimiter(self.settings.query_threads)
        return self._limiter

    @property
    def index(self) -> ClipIndex:
        self._maybe_refresh()
        return self._index

    @property
    def frames(self) -> ServingFrames:
        self._maybe_refresh()
        return self._frames

    def wait_for_rebuild(self, timeout_s: float = 60.0) -> None:
        """Block until a running rebuild is done (tests, CLI)."""
        if self._rebuilding.acquire(timeout=timeout_s):
            self._rebuilding.release()
