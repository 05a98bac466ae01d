"""API keys: random secrets stored only as SHA-256 hashes, each with per-source license grants.

A grant records which license of the source was accepted and when. A key may be `commercial`:
then it can never see a source whose license forbids commercial use. Revoked keys stay in the
store (audit) but authenticate no more. The store is a SQLite file, so `openego keys ...` can
change it while a server reads it.
"""

from __future__ import annotations

import hashlib
import os
import secrets
import sqlite3
import threading
import time
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

from schemas.records import LicenseInfo
from schemas.sources import SOURCE_IDS

KEY_PREFIX = "oek_"

_SCHEMA = """
CREATE TABLE IF NOT EXISTS api_keys (
    key_id TEXT PRIMARY KEY,
    name TEXT NOT NULL,
    key_hash TEXT NOT NULL UNIQUE,
    commercial INTEGER NOT NULL,
    created_at TEXT NOT NULL,
    revoked_at TEXT
);
CREATE TABLE IF NOT EXISTS grants (
    key_id TEXT NOT NULL REFERENCES api_keys(key_id),
    source TEXT NOT NULL,
    license_id TEXT NOT NULL,
    accepted_at TEXT NOT NULL,
    PRIMARY KEY (key_id, source)
);
"""


class KeyStoreError(ValueError):
    """A key could not be created or changed (unknown source, refused grant, unknown key id)."""


@dataclass(frozen=True)
class Grant:
    source: str
    license_id: str
    accepted_at: str


@dataclass(frozen=True)
class ApiKey:
    key_id: str
    name: str
    commercial: bool
    created_at: str
    revoked_at: str | None
    grants: tuple[Grant, ...] = field(default_factory=tuple)

    @property
    def revoked(self) -> bool:
        return self.revoked_at is not None


def hash_key(key: str) -> str:
    # Keys carry 256 random bits, so a plain SHA-256 is enough (no password stretching needed).
    return hashlib.sha256(key.encode("utf-8")).hexdigest()


def keys_path(data_dir: str | Path) -> Path:
    return Path(data_dir) / "api" / "keys.sqlite3"


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


class KeyStore:
    """The key file of one data directory."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._local = threading.local()
        self._cache: dict[str, tuple[ApiKey | None, float]] = {}  # key hash -> (answer, when)
        self._cache_state: tuple = ()
        self._cache_lock = threading.Lock()
        if not self.path.exists():
            os.close(os.open(self.path, os.O_WRONLY | os.O_CREAT, 0o600))
        with self._connect() as con:
            con.execute("PRAGMA journal_mode=WAL")
            con.executescript(_SCHEMA)
        # Owner only, also for a store made before this rule (SQLite gives -wal/-shm the same mode).
        for f in (
            self.path,
            self.path.with_name(self.path.name + "-wal"),
            self.path.with_name(self.path.name + "-shm"),
        ):
            if f.exists():
                os.chmod(f, 0o600)

    @classmethod
    def for_data_dir(cls, data_dir: str | Path) -> KeyStore:
        return cls(keys_path(data_dir))

    @contextmanager
    def _connect(self) -> Iterator[sqlite3.Connection]:
        con = sqlite3.connect(self.path, timeout=10.0)
        try:
            with con:
                yield con
        finally:
            con.close()

    def create(
        self,
        name: str,
        grants: list[str],
        licenses: Mapping[str, LicenseInfo],
        *,
        commercial: bool = False,
    ) -> tuple[str, ApiKey]:
        """A new key (returned once, in clear) granted `grants`, accepting their current licenses."""
        if not name.strip():
            raise KeyStoreError("a key needs a non-empty name")
        wanted = list(dict.fromkeys(s.strip() for s in grants if s.strip()))
        for src in wanted:
            if src not in SOURCE_IDS:
                raise KeyStoreError(f"unknown source {src!r}; expected some of {', '.join(SOURCE_IDS)}")
            if src not in licenses:
                raise KeyStoreError(f"source {src!r} has no license facts; cannot grant it")
            if commercial and not licenses[src].commercial_use:
                raise KeyStoreError(
                    f"source {src!r} is licensed {licenses[src].license_id}, which forbids commercial "
                    "use: it cannot be granted to a commercial key"
                )
        key = KEY_PREFIX + secrets.token_urlsafe(32)
        key_id = secrets.token_hex(6)
        now = _now()
        with self._connect() as con:
            con.execute(
                "INSERT INTO api_keys (key_id, name, key_hash, commercial, created_at) VALUES (?,?,?,?,?)",
                (key_id, name, hash_key(key), int(commercial), now),
            )
            con.executemany(
                "INSERT INTO grants (key_id, source, license_id, accepted_at) VALUES (?,?,?,?)",
                [(key_id, s, licenses[s].license_id, now) for s in wanted],
            )
        return key, self.get(key_id)

    def _load(self, con: sqlite3.Connection, row: tuple) -> ApiKey:
        key_id, name, commercial, created_at, revoked_at = row
        grants = tuple(
            Grant(s, lic, at)
            for s, lic, at in con.execute(
                "SELECT source, license_id, accepted_at FROM grants WHERE key_id = ? ORDER BY source",
                (key_id,),
            )
        )
        return ApiKey(key_id, name, bool(commercial), created_at, revoked_at, grants)

    _COLS = "key_id, name, commercial, created_at, revoked_at"

    def get(self, key_id: str) -> ApiKey:
        with self._connect() as con:
            row = con.execute(f"SELECT {self._COLS} FROM api_keys WHERE key_id = ?", (key_id,)).fetchone()
            if row is None:
                raise KeyStoreError(f"no key with id {key_id!r}")
            return self._load(con, row)

    CACHE_MAX_AGE_S = 1.0
    CACHE_MAX_KEYS = 10_000

    def _files_state(self) -> tuple:
        """(mtime, size) of the store and its WAL: every commit changes one of them."""
        out: list[int] = []
        for f in (self.path, self.path.with_name(self.path.name + "-wal")):
            try:
                st = os.stat(f)
                out += (st.st_mtime_ns, st.st_size, st.st_ino)
            except FileNotFoundError:
                out += (0, 0, 0)
        return tuple(out)

    def authenticate(self, key: str) -> ApiKey | None:
        """The live (not revoked) key whose hash matches, else None.

        Answers are cached while the store's files are unchanged (two stats instead of two
        SELECTs a request) and for at most CACHE_MAX_AGE_S: a revocation applies to the next
        request, or within that second should a commit leave size and mtime (coarse clock) alike.
        """
        if not key.startswith(KEY_PREFIX) or len(key) > 200:
            return None
        h = hash_key(key)
        state, now = self._files_state(), time.monotonic()
        with self._cache_lock:
            if state != self._cache_state or len(self._cache) >= self.CACHE_MAX_KEYS:
                self._cache, self._cache_state = {}, state
            hit = self._cache.get(h)
            if hit is not None and now - hit[1] < self.CACHE_MAX_AGE_S:
                return hit[0]
        found = self._lookup(h)
        with self._cache_lock:
            if state == self._cache_state:
                self._cache[h] = (found, now)
        return found

    def _lookup(self, key_hash: str) -> ApiKey | None:
        # Hot path: one long-lived read connection per thread; each SELECT sees the latest commit,
        # so a revocation by `openego keys revoke` applies to the very next request.
        con = getattr(self._local, "con", None)
        if con is None:
            con = self._local.con = sqlite3.connect(self.path, timeout=10.0, isolation_level=None)
        row = con.execute(
            f"SELECT {self._COLS} FROM api_keys WHERE key_hash = ? AND revoked_at IS NULL", (key_hash,)
        ).fetchone()
        return None if row is None else self._load(con, row)

    def list(self) -> list[ApiKey]:
        with self._connect() as con:
            rows = con.execute(f"SELECT {self._COLS} FROM api_keys ORDER BY created_at, key_id").fetchall()
            return [self._load(con, r) for r in rows]

    def revoke(self, key_id: str) -> ApiKey:
        with self._connect() as con:
            cur = con.execute(
                "UPDATE api_keys SET revoked_at = ? WHERE key_id = ? AND revoked_at IS NULL", (_now(), key_id)
            )
            if cur.rowcount == 0:
                exists = con.execute("SELECT 1 FROM api_keys WHERE key_id = ?", (key_id,)).fetchone()
                if exists is None:
                    raise KeyStoreError(f"no key with id {key_id!r}")
        return self.get(key_id)
