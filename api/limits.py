"""Per-key budgets: a token-bucket request rate, and how many requests one key may have running.

Both answer 429 with `Retry-After` when exhausted (see api.deps / api.work); neither keeps more
than one small record per key seen recently.

With `openego serve --workers N` the request rate is shared by the worker processes
(`SharedRateLimiter`, one SQLite row per key), so a key gets `rate_per_s` in all, never N times it.
The concurrency limit (`InFlight`) stays per process: it protects one worker's query threads, so
a key may run up to `max_in_flight_per_key` requests in each worker (docs/api.md).
"""

from __future__ import annotations

import math
import sqlite3
import threading
import time
from contextlib import contextmanager
from pathlib import Path


class TooManyRequests(Exception):
    def __init__(self, retry_after_s: float, why: str):
        self.retry_after_s = max(1, math.ceil(retry_after_s))
        self.why = why
        super().__init__(why)


class RateLimiter:
    """`rate` requests a second per key, bursts up to `burst`."""

    def __init__(self, rate: float, burst: int, *, max_keys: int = 100_000):
        self.rate, self.burst, self.max_keys = float(rate), float(burst), max_keys
        self._buckets: dict[str, tuple[float, float]] = {}  # key id -> (tokens, at)
        self._lock = threading.Lock()

    def take(self, key_id: str) -> None:
        if self.rate <= 0:
            return
        now = time.monotonic()
        with self._lock:
            tokens, at = self._buckets.get(key_id, (self.burst, now))
            tokens = min(self.burst, tokens + (now - at) * self.rate)
            if tokens < 1.0:
                self._buckets[key_id] = (tokens, now)
                raise TooManyRequests((1.0 - tokens) / self.rate, "request rate limit of this key")
            if len(self._buckets) >= self.max_keys and key_id not in self._buckets:
                self._buckets.clear()  # bounded memory; every key starts again with a full bucket
            self._buckets[key_id] = (tokens - 1.0, now)


class SharedRateLimiter:
    """`RateLimiter` whose buckets live in one SQLite file shared by the worker processes.

    Each take is one short write transaction (WAL, no fsync: the buckets are soft state; a lost
    update after a crash only refills a bucket). Times are CLOCK_MONOTONIC, the same in every
    process of one machine, so the file is for the workers of one server, never a network share.
    """

    _PRUNE_EVERY = 10_000  # takes between deletions of full (idle) buckets

    def __init__(self, path: str | Path, rate: float, burst: int):
        self.rate, self.burst = float(rate), float(burst)
        self.path = Path(path)
        self._lock = threading.Lock()
        self._con = sqlite3.connect(self.path, timeout=10.0, isolation_level=None, check_same_thread=False)
        self._con.execute("PRAGMA journal_mode=WAL")
        self._con.execute("PRAGMA synchronous=OFF")
        self._con.execute(
            "CREATE TABLE IF NOT EXISTS buckets (key_id TEXT PRIMARY KEY, tokens REAL, at REAL)"
        )
        self._takes = 0

    def take(self, key_id: str) -> None:
        if self.rate <= 0:
            return
        with self._lock:
            con = self._con
            con.execute("BEGIN IMMEDIATE")
            try:
                now = time.monotonic()  # read under the file lock: times only grow in the table
                row = con.execute("SELECT tokens, at FROM buckets WHERE key_id = ?", (key_id,)).fetchone()
                tokens, at = row if row is not None else (self.burst, now)
                tokens = min(self.burst, tokens + max(0.0, now - at) * self.rate)
                ok = tokens >= 1.0
                con.execute(
                    "INSERT OR REPLACE INTO buckets VALUES (?, ?, ?)",
                    (key_id, tokens - 1.0 if ok else tokens, now),
                )
                self._takes += 1
                if self._takes % self._PRUNE_EVERY == 0:
                    con.execute("DELETE FROM buckets WHERE at < ?", (now - self.burst / self.rate,))
                con.execute("COMMIT")
            except BaseException:
                con.execute("ROLLBACK")
                raise
        if not ok:
            raise TooManyRequests((1.0 - tokens) / self.rate, "request rate limit of this key")

    def close(self) -> None:
        self._con.close()


class InFlight:
    """At most `limit` requests of one key doing query work at the same time."""

    def __init__(self, limit: int):
        self.limit = limit
        self._n: dict[str, int] = {}
        self._lock = threading.Lock()

    def acquire(self, key_id: str) -> None:
        with self._lock:
            n = self._n.get(key_id, 0)
            if n >= self.limit:
                raise TooManyRequests(1.0, "concurrent request limit of this key")
            self._n[key_id] = n + 1

    def release(self, key_id: str) -> None:
        with self._lock:
            n = self._n[key_id] - 1
            if n:
                self._n[key_id] = n
            else:
                del self._n[key_id]

    @contextmanager
    def slot(self, key_id: str):
        self.acquire(key_id)
        try:
            yield
        finally:
            self.release(key_id)
