"""Clip queries with gating: the one code path the HTTP routes and the notebook client share."""

from __future__ import annotations

import base64
import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass

from api.gating import Access
from api.index import ClipFilter, ClipIndex, ClipRow
from schemas.sources import ACTORS, SOURCE_IDS

MAX_TEXT_CHARS = 500
MAX_TASK_CHARS = 200
MAX_CURSOR_CHARS = 500
MAX_LIMIT = 1000  # hard cap on a page; settings.max_limit may only lower it


class QueryError(ValueError):
    """The request cannot be answered as asked (bad cursor, bad value): a 422 for HTTP."""

    def __init__(self, field: str, message: str):
        self.field = field
        self.message = message
        super().__init__(f"{field}: {message}")


@dataclass(frozen=True)
class ClipQuery:
    task: str | None = None
    actor: str | None = None
    text: str | None = None
    source: str | None = None
    commercial_use: bool | None = None
    limit: int = 50
    cursor: str | None = None

    def check(self, max_limit: int) -> None:
        if self.source is not None and self.source not in SOURCE_IDS:
            raise QueryError("source", f"unknown source {self.source!r}; expected one of {list(SOURCE_IDS)}")
        if self.actor is not None and self.actor not in ACTORS:
            raise QueryError("actor", f"unknown actor {self.actor!r}; expected one of {list(ACTORS)}")
        if not 1 <= self.limit <= max_limit:
            raise QueryError("limit", f"must be between 1 and {max_limit}")
        if self.text is not None and len(self.text) > MAX_TEXT_CHARS:
            raise QueryError("text", f"at most {MAX_TEXT_CHARS} characters")
        if self.task is not None and len(self.task) > MAX_TASK_CHARS:
            raise QueryError("task", f"at most {MAX_TASK_CHARS} characters")

    def fingerprint(self, principal: str, index_fp: str) -> str:
        """Identifies the result sequence a cursor walks: filters, caller and index version."""
        key = json.dumps(
            [self.task, self.actor, self.text, self.source, self.commercial_use, principal, index_fp]
        )
        return hashlib.sha256(key.encode()).hexdigest()[:16]


@dataclass(frozen=True)
class ClipPage:
    items: list[ClipRow]
    withheld: int
    next_cursor: str | None


def _encode_cursor(fp: str, last: ClipRow, text: bool) -> str:
    body = {"q": fp, "s": last.seq}
    if text:
        body["w"] = last.score_units
    raw = json.dumps(body, separators=(",", ":")).encode()
    return base64.urlsafe_b64encode(raw).decode().rstrip("=")


def _decode_cursor(cursor: str, fp: str, text: bool) -> tuple[int, int | None]:
    bad = QueryError("cursor", "not a cursor this server issued; start again without one")
    if len(cursor) > MAX_CURSOR_CHARS:
        raise bad
    try:
        body = json.loads(base64.urlsafe_b64decode(cursor + "=" * (-len(cursor) % 4)))
    except (ValueError, UnicodeDecodeError):
        raise bad from None
    if not isinstance(body, dict) or not isinstance(body.get("q"), str):
        raise bad
    if body["q"] != fp:
        raise QueryError(
            "cursor", "this cursor belongs to another query, key or index version; start again without one"
        )
    seq, w = body.get("s"), body.get("w")
    if type(seq) is not int or not (0 <= seq < 2**31):
        raise bad
    if text and (type(w) is not int or abs(w) >= 2**62):
        raise bad
    return seq, (w if text else None)


def run_clip_query(index: ClipIndex, access: Access, q: ClipQuery, *, max_limit: int = 1000) -> ClipPage:
    """One page of clips the caller may see, plus how many matches their grants withhold."""
    q.check(max_limit)
    wanted: Sequence[str] = [q.source] if q.source is not None else SOURCE_IDS
    if q.commercial_use is not None:
        wanted = [
            s for s in wanted if s in index.licenses and index.licenses[s].commercial_use == q.commercial_use
        ]
    visible = [s for s in wanted if access.can_see(s)]
    denied = [s for s in wanted if not access.can_see(s)]
    task_ids = index.task_ids(q.task) if q.task is not None else None
    shown = ClipFilter(visible, task_ids, q.actor)
    hidden = ClipFilter(denied, task_ids, q.actor)
    fp = q.fingerprint(access.principal, index.fingerprint)
    text = q.text is not None and q.text.strip() != ""
    if text:
        terms = index.term_ids(q.text)
        after = None
        if q.cursor is not None:
            seq, w = _decode_cursor(q.cursor, fp, True)
            after = (w, seq)
        rows, withheld = index.search(terms, shown, hidden, after, q.limit + 1)
    else:
        after_seq = _decode_cursor(q.cursor, fp, False)[0] if q.cursor is not None else None
        rows = index.list_clips(shown, after_seq, q.limit + 1)
        withheld = index.count_clips(hidden)
    more = len(rows) > q.limit
    rows = rows[: q.limit]
    nxt = _encode_cursor(fp, rows[-1], text) if more and rows else None
    return ClipPage(rows, withheld, nxt)
