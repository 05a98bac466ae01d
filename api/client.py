"""Notebook access with the server's gating: a key or an explicit grant list, never the raw warehouse.

    from api.client import OpenEgoClient
    c = OpenEgoClient(data_dir, grants=["hocap", "captaincook4d"])           # or key="oek_..."
    page = c.clips(text="picks up the cup", actor="right_hand")
    frames = c.joints(page.items[0].clip_id)                                 # pyarrow.Table

`RemoteClient(base_url, key)` does the same over HTTP against `openego serve`.
"""

from __future__ import annotations

import io
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import httpx
import pyarrow as pa

from api.cursors import CursorCodec, load_or_create_secret
from api.frames import ServingFrames
from api.gating import Access, access_for_grants, access_for_key
from api.index import ClipIndex, ClipRow
from api.index_build import build_index
from api.keys import KeyStore
from api.query import ClipPage, ClipQuery, run_clip_query


class AccessDenied(PermissionError):
    """The clip's source is not visible to this key or grant list."""


class OpenEgoClient:
    """Queries the serving index of a local data directory, gated exactly like the HTTP API."""

    def __init__(
        self,
        data_dir: str | Path,
        *,
        key: str | None = None,
        grants: Iterable[str] | None = None,
        commercial: bool = False,
    ):
        if (key is None) == (grants is None):
            raise ValueError(
                "give exactly one of key= (an API key) or grants= (sources whose licenses you accept)"
            )
        self.data_dir = Path(data_dir)
        self._index = ClipIndex(build_index(self.data_dir))
        self._cursors = CursorCodec(load_or_create_secret(self.data_dir / "api" / "server_secret"))
        self._frames = ServingFrames(self.data_dir)
        if key is not None:
            found = KeyStore.for_data_dir(self.data_dir).authenticate(key)
            if found is None:
                raise AccessDenied("unknown or revoked API key")
            self.access: Access = access_for_key(found, self._index.licenses)
        else:
            self.access = access_for_grants(list(grants or []), self._index.licenses, commercial=commercial)

    def sources(self) -> list[dict[str, Any]]:
        return [
            {**lic.model_dump(), "access": self.access.can_see(s), "reason": self.access.refused.get(s)}
            for s, lic in sorted(self._index.licenses.items())
        ]

    def clips(self, *, limit: int = 50, cursor: str | None = None, **filters: Any) -> ClipPage:
        """Filters: task, actor, text, source, commercial_use (as in GET /v1/clips)."""
        q = ClipQuery(limit=limit, cursor=cursor, **filters)
        return run_clip_query(self._index, self.access, q, self._cursors)

    def iter_clips(self, *, page_size: int = 500, **filters: Any) -> Iterator[ClipRow]:
        cursor = None
        while True:
            page = self.clips(limit=page_size, cursor=cursor, **filters)
            yield from page.items
            if page.next_cursor is None:
                return
            cursor = page.next_cursor

    def clip(self, clip_id: str) -> ClipRow | None:
        """The clip, or None when it is unknown or of a source this caller may not see."""
        return self._index.clip(clip_id, sorted(self.access.visible))

    def joints(self, clip_id: str) -> pa.Table:
        clip = self._index.clip(clip_id, sorted(self.access.visible))
        if clip is None:  # unknown, or of a source this caller may not see: the same answer
            raise KeyError(f"unknown clip {clip_id!r}")
        return self._frames.read(clip.source, clip.recording_id, clip.t_start, clip.t_end)

    def close(self) -> None:
        self._index.close()


class RemoteClient:
    """The same calls against a running server (`openego serve`)."""

    def __init__(self, base_url: str, key: str, *, timeout_s: float = 30.0):
        self._http = httpx.Client(base_url=base_url, headers={"X-API-Key": key}, timeout=timeout_s)

    def _get(self, path: str, **params: Any) -> httpx.Response:
        r = self._http.get(path, params={k: v for k, v in params.items() if v is not None})
        if r.status_code == 403:
            raise AccessDenied(r.json().get("detail"))
        r.raise_for_status()
        return r

    def sources(self) -> list[dict[str, Any]]:
        return self._get("/v1/sources").json()["sources"]

    def clips(self, **params: Any) -> dict[str, Any]:
        return self._get("/v1/clips", **params).json()

    def iter_clips(self, *, page_size: int = 500, **filters: Any) -> Iterator[dict[str, Any]]:
        cursor = None
        while True:
            page = self.clips(limit=page_size, cursor=cursor, **filters)
            yield from page["items"]
            if page["next_cursor"] is None:
                return
            cursor = page["next_cursor"]

    def joints(self, clip_id: str) -> pa.Table:
        r = self._get(f"/v1/clips/{clip_id}/joints", format="arrow")
        return pa.ipc.open_stream(io.BytesIO(r.content)).read_all()

    def close(self) -> None:
        self._http.close()
