"""The running server's state: settings, key store, current index and frame store.

The index is rebuilt in the background when the warehouse files change (checked at most every
`index_check_interval_s`); requests keep using the previous index until the new one is ready.
"""

from __future__ import annotations

import hashlib
import logging
import threading
import time
from pathlib import Path

from api.frames import FrameStore
from api.index import ClipIndex, build_index, warehouse_fingerprint
from api.keys import KeyStore
from api.settings import ApiSettings
from openego_assets import warehouse

log = logging.getLogger("openego.api")


def _frames_fingerprint(data_dir: Path) -> str:
    h = hashlib.sha256()
    for f in sorted(warehouse.table_dir(data_dir, "hand_frames").glob("source=*/*.parquet")):
        st = f.stat()
        h.update(f"{f}|{st.st_size}|{st.st_mtime_ns}\n".encode())
    return h.hexdigest()


class Service:
    def __init__(self, settings: ApiSettings):
        self.settings = settings
        self.data_dir = Path(settings.data_dir)
        self.keys = KeyStore.for_data_dir(self.data_dir)
        self._index = self._open_index(build_index(self.data_dir, memory_limit=settings.duckdb_memory_limit))
        self._frames_fp = _frames_fingerprint(self.data_dir)
        self._frames = FrameStore(self.data_dir)
        self._last_check = time.monotonic()
        self._rebuilding = threading.Lock()

    def _open_index(self, path: Path) -> ClipIndex:
        s = self.settings
        return ClipIndex(path, memory_limit=s.duckdb_memory_limit, threads=s.duckdb_threads)

    def _rebuild(self) -> None:
        try:
            path = build_index(self.data_dir, memory_limit=self.settings.duckdb_memory_limit)
            self._index = self._open_index(path)
            log.info("serving index %s", path.name)
        except Exception:  # keep serving the previous index; the next check retries
            log.exception("index rebuild failed; still serving %s", self._index.path.name)
        finally:
            self._rebuilding.release()

    def _maybe_refresh(self) -> None:
        now = time.monotonic()
        if now - self._last_check < self.settings.index_check_interval_s:
            return
        self._last_check = now
        if warehouse_fingerprint(self.data_dir) != self._index.fingerprint and self._rebuilding.acquire(
            blocking=False
        ):
            threading.Thread(target=self._rebuild, name="index-rebuild", daemon=True).start()
        fp = _frames_fingerprint(self.data_dir)
        if fp != self._frames_fp:
            self._frames, self._frames_fp = FrameStore(self.data_dir), fp

    @property
    def index(self) -> ClipIndex:
        self._maybe_refresh()
        return self._index

    @property
    def frames(self) -> FrameStore:
        self._maybe_refresh()
        return self._frames

    def wait_for_rebuild(self, timeout_s: float = 60.0) -> None:
        """Block until a running rebuild is done (tests, CLI)."""
        if self._rebuilding.acquire(timeout=timeout_s):
            self._rebuilding.release()
