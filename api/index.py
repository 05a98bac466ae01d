"""The query engine of the serving index: read-only queries on one memory-mapped index folder.

The folder is built by api/index_build.py; its layout is described in api/index_format.py.
"""

from __future__ import annotations

import bisect
import dataclasses
import functools
import hashlib
import json
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import duckdb
import numpy as np
import pyarrow as pa

from api.index_format import BM25_B, BM25_K1, WEIGHT_SCALE, load_fts
from schemas.records import LicenseInfo
from schemas.sources import ACTORS, SOURCE_IDS


class QueryDeadline(Exception):
    """The request's time budget ran out; the work stops where it is (a 503 for HTTP)."""


def check_deadline(deadline: float | None) -> None:
    if deadline is not None and time.monotonic() > deadline:
        raise QueryDeadline()


@dataclass(frozen=True)
class ClipRow:
    seq: int
    clip_id: str
    primitive_id: str
    recording_id: str
    source: str
    task: str | None
    actor: str
    label: str
    objects: list[str]
    t_start: float
    t_end: float
    # The span the primitive scoring refined (docs/primitives.md); the original where none.
    t_start_refined: float | None = None
    t_end_refined: float | None = None
    score_units: int | None = None  # BM25 score in 1e-6 units (text search only)

    def with_spans(self, spans: str) -> ClipRow:
        """This clip with its original span, or (spans="refined") its refined one as t_start/t_end."""
        if spans != "refined" or self.t_start_refined is None or self.t_end_refined is None:
            return self
        return dataclasses.replace(self, t_start=self.t_start_refined, t_end=self.t_end_refined)

    @property
    def score(self) -> float | None:
        return None if self.score_units is None else self.score_units / WEIGHT_SCALE


@dataclass(frozen=True)
class ClipFilter:
    """Server-side filter (visible or withheld sources, task ids, actor); never SQL text."""

    sources: Sequence[str]
    task_ids: Sequence[int] | None = None  # None: any task
    actor: str | None = None

    @property
    def empty(self) -> bool:
        return not self.sources or (self.task_ids is not None and not self.task_ids)


class _SortedStrings:
    """Binary-searchable view of a sorted Arrow string column (no copy into Python)."""

    def __init__(self, col: pa.ChunkedArray):
        self._col = col

    def __len__(self) -> int:
        return len(self._col)

    def __getitem__(self, i: int) -> str:
        return self._col[i].as_py()


class ClipIndex:
    """Read-only queries on one index folder.

    Everything a request touches is memory-mapped from files the build wrote (RSS stays bounded by
    the pages in use): clip rows by seq (Arrow), per-clip source/task/actor codes, and postings
    per term (numpy). Filters without text never scan: each (source, task, actor) is a run of seq
    (`runs`), so a page is the next `limit` seqs of the selected runs. Text
    scores sum the query terms' integer weights per clip; ties break by seq. DuckDB (with the fts
    extension) only tokenizes and stems the query, exactly as it did the labels.
    """

    DENSE_SPAN_PER_POSTING = 8  # sum scores densely when postings > span / this (else merge-sort)

    def __init__(self, path: str | Path, *, memory_limit: str = "1GB", threads: int = 2):
        self.path = Path(path)
        self._con = duckdb.connect(
            str(self.path / "index.duckdb"),
            read_only=True,
            config={"memory_limit": memory_limit, "threads": threads},
        )
        load_fts(self._con)
        self._local = threading.local()
        meta = dict(self._con.execute("SELECT key, value FROM meta").fetchall())
        self.fingerprint: str = meta["fingerprint"]
        self._source_fp = {k.split(":", 1)[1]: v for k, v in meta.items() if k.startswith("source:")}
        self.licenses: dict[str, LicenseInfo] = {
            s: LicenseInfo(**json.loads(j))
            for s, j in self._con.execute("SELECT source, info FROM licenses").fetchall()
        }
        # Per task id (one per source and task), every text the filter matches: the task as
        # stored, plus its tasks-table names (normalized text, the source's own id and name).
        self._task_names: list[tuple[str, int]] = [
            (str(n).casefold(), i)
            for n, i in self._con.execute(
                "SELECT task, task_id FROM tasks UNION SELECT name, task_id FROM task_names"
            ).fetchall()
        ]
        self._terms: dict[str, int] = dict(
            self._con.execute("SELECT term, termid FROM fts_main_texts.dict").fetchall()
        )
        runs = self._con.execute(
            "SELECT src, coalesce(task_id, -1) AS task, act, lo, hi FROM runs ORDER BY lo"
        ).fetchnumpy()
        self._run_src, self._run_task, self._run_act, self._run_lo, self._run_hi = (
            np.asarray(runs[k]).astype(np.int64) for k in ("src", "task", "act", "lo", "hi")
        )
        self.num_clips = int(self._run_hi.max()) if len(self._run_hi) else 0
        clips = pa.ipc.open_file(pa.memory_map(str(self.path / "clips.arrow")))
        self._batches = [clips.get_batch(i) for i in range(clips.num_record_batches)]  # zero-copy views
        self._batch_start = np.cumsum([0] + [b.num_rows for b in self._batches])[:-1]
        self._columns = [b.columns for b in self._batches]
        ids = pa.ipc.open_file(pa.memory_map(str(self.path / "clip_ids.arrow"))).read_all()
        self._ids = _SortedStrings(ids["clip_id"])
        self._id_seq = ids["seq"]
        # Codes in memory (6 bytes a clip); postings mapped, as plain ndarray views (memmap's
        # subclass overhead costs more than the gathers themselves).
        mapped = lambda name: np.asarray(np.load(self.path / name, mmap_mode="r"))  # noqa: E731
        self._src, self._task, self._act = (
            np.load(self.path / f) for f in ("src.npy", "task.npy", "act.npy")
        )
        self._post_off = np.load(self.path / "post_offsets.npy")
        self._post_seq, self._post_code = mapped("post_seq.npy"), mapped("post_code.npy")
        self._term_df = np.load(self.path / "term_df.npy")  # (terms, sources)
        self._source_stats = np.load(self.path / "source_stats.npy")  # (sources, [clips, text length])
        self._tf_len = np.load(self.path / "tf_len.npy")  # (codes, [tf, len])

    def _cur(self) -> duckdb.DuckDBPyConnection:
        cur = getattr(self._local, "cur", None)
        if cur is None:
            cur = self._con.cursor()
            load_fts(cur)
            self._local.cur = cur
        return cur

    def close(self) -> None:
        self._con.close()

    @functools.lru_cache(maxsize=1024)  # noqa: B019 (one index per server; bounded)
    def task_ids(self, pattern: str) -> tuple[int, ...]:
        """Tasks whose stored task, normalized task text or source id/name contains `pattern`,
        case-insensitively (in Python: no SQL involved)."""
        p = pattern.casefold()
        return tuple(sorted({i for t, i in self._task_names if p in t}))

    def data_version(self, sources: Sequence[str]) -> str:
        """Hash of the input files of `sources` only: changes when their data changes, and never
        with a source outside them."""
        h = hashlib.sha256("|".join(f"{s}={self._source_fp.get(s, '')}" for s in sorted(sources)).encode())
        return h.hexdigest()[:20]

    def query_words(self, text: str) -> tuple[str, ...]:
        """The distinct stems of a query, as the tokenizer sees them (no data involved)."""
        return self._stems("".join(ch if ch.isprintable() else " " for ch in text))

    def term_ids(self, text: str) -> list[int]:
        """The index's term ids of the query's words, tokenized and stemmed by the fts extension."""
        text = "".join(ch if ch.isprintable() else " " for ch in text)
        stems = self._stems(text)
        return sorted({self._terms[t] for t in stems if t in self._terms})

    @functools.lru_cache(maxsize=4096)  # noqa: B019 (one index per server; bounded)
    def _stems(self, text: str) -> tuple[str, ...]:
        rows = (
            self._cur()
            .execute("SELECT DISTINCT stem(unnest(fts_main_texts.tokenize(?)), 'porter')", [text])
            .fetchall()
        )
        return tuple(t for (t,) in rows)

    # --- filters -------------------------------------------------------------------------

    def _runs(self, flt: ClipFilter) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi) of the runs the filter selects, in seq order."""
        mask = np.isin(self._run_src, [SOURCE_IDS.index(s) for s in flt.sources])
        if flt.task_ids is not None:
            mask &= np.isin(self._run_task, list(flt.task_ids))
        if flt.actor is not None:
            mask &= self._run_act == ACTORS.index(flt.actor)
        return self._run_lo[mask], self._run_hi[mask]

    def _rows_by_seq(
        self, seq_ids: Sequence[int] | np.ndarray, scores: Sequence[int] | np.ndarray | None = None
    ) -> list[ClipRow]:
        if not len(seq_ids):
            return []
        seqs = np.asarray(seq_ids, np.int64)
        which = np.searchsorted(self._batch_start, seqs, side="right") - 1
        # take() on a mapped batch (never on a slice: see frames.read) for rows that share a batch;
        # scalar reads for scattered ones, where a take per batch would cost a kernel call per column.
        by_seq: dict[int, dict] = {}
        names = self._batches[0].schema.names if self._batches else []
        batches, counts = np.unique(which, return_counts=True)
        for b, n in zip(batches.tolist(), counts.tolist(), strict=True):
            mine = seqs[which == b]
            local = mine - int(self._batch_start[b])
            if n >= 8:
                got = self._batches[b].take(pa.array(local)).to_pylist()
            else:
                cols = self._columns[b]
                got = [{k: c[j].as_py() for k, c in zip(names, cols, strict=True)} for j in local.tolist()]
            by_seq.update(zip(mine.tolist(), got, strict=True))
        rows = [by_seq[q] for q in seqs.tolist()]
        if scores is None:
            return [ClipRow(**r) for r in rows]
        return [ClipRow(**r, score_units=int(w)) for r, w in zip(rows, scores, strict=True)]

    def seq_of(self, clip_id: str) -> int | None:
        i = bisect.bisect_left(self._ids, clip_id)
        return self._id_seq[i].as_py() if i < len(self._ids) and self._ids[i] == clip_id else None

    def list_clips(self, flt: ClipFilter, after_seq: int | None, limit: int) -> list[ClipRow]:
        if flt.empty:
            return []
        los, his = self._runs(flt)
        start = -1 if after_seq is None else after_seq
        seqs: list[int] = []
        for lo, hi in zip(los.tolist(), his.tolist(), strict=True):
            if hi <= start + 1:
                continue
            a = max(lo, start + 1)
            seqs += range(a, min(hi, a + limit - len(seqs)))
            if len(seqs) >= limit:
                break
        return self._rows_by_seq(seqs)

    # --- text ----------------------------------------------------------------------------

    def _intervals(self, flt: ClipFilter) -> tuple[np.ndarray, np.ndarray]:
        """The filter's seq runs with adjacent ones merged: [lo, hi) intervals in seq order."""
        if flt.empty:
            return np.empty(0, np.int64), np.empty(0, np.int64)
        los, his = self._runs(flt)
        if len(los) == 0:
            return los, his
        new = np.concatenate(([True], los[1:] != his[:-1]))  # a run not continuing the previous one
        starts = np.flatnonzero(new)
        ends = np.concatenate((starts[1:], [len(los)])) - 1
        return los[starts], his[ends]

    def _term_hits(self, t: int, los: np.ndarray, his: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(seq, tf/length code) of term `t` inside the intervals. A term's postings are sorted by
        seq and seq order is (source, task, actor) order, so a filter is a few binary searches."""
        if not 0 <= t < len(self._post_off) - 1 or len(los) == 0:
            return np.empty(0, np.int32), np.empty(0, np.int32)
        o0, o1 = int(self._post_off[t]), int(self._post_off[t + 1])
        arr = self._post_seq[o0:o1]
        a = np.searchsorted(arr, los) + o0
        b = np.searchsorted(arr, his) + o0
        keep = b > a
        a, b = a[keep].tolist(), b[keep].tolist()
        if len(a) == 1:
            return self._post_seq[a[0] : b[0]], self._post_code[a[0] : b[0]]
        seqs = np.concatenate([self._post_seq[i:j] for i, j in zip(a, b, strict=True)] or [arr[:0]])
        codes = np.concatenate([self._post_code[i:j] for i, j in zip(a, b, strict=True)] or [arr[:0]])
        return seqs, codes

    def term_weights(self, t: int, sources: Sequence[str]) -> np.ndarray:
        """Integer BM25 weight (1e-6 units) of term `t` for each (tf, length) code, with the
        statistics of `sources` only: clips, mean text length and document frequency summed over
        them (per-source counts precomputed), so hidden sources change no score."""
        cols = [SOURCE_IDS.index(s) for s in sources]
        n_docs, sum_len = (int(v) for v in self._source_stats[cols].sum(axis=0))
        df = int(self._term_df[t, cols].sum()) if 0 <= t < len(self._term_df) else 0
        if n_docs == 0 or df == 0:
            return np.zeros(len(self._tf_len), np.int64)
        idf = np.log(1 + (n_docs - df + 0.5) / (df + 0.5))
        tf, length = self._tf_len[:, 0], self._tf_len[:, 1]
        rel = length / (sum_len / n_docs) if sum_len else np.zeros_like(length)
        w = idf * tf * (BM25_K1 + 1) / (tf + BM25_K1 * (1 - BM25_B + BM25_B * rel))
        return np.rint(WEIGHT_SCALE * w).astype(np.int64)

    def _matches(
        self, terms: Sequence[int], flt: ClipFilter, deadline: float | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(seq, score units) of the clips matching any term and the filter, one row per clip.
        Scores use the statistics of the filter's sources (the caller's visible ones)."""
        los, his = self._intervals(flt)
        hits = []
        for t in terms:
            check_deadline(deadline)
            seqs, codes = self._term_hits(t, los, his)
            hits.append((seqs, self.term_weights(t, flt.sources)[codes] if len(codes) else codes))
        check_deadline(deadline)
        if not hits:
            return np.empty(0, np.int64), np.empty(0, np.int64)
        if len(hits) == 1:
            return hits[0][0].astype(np.int64), hits[0][1].astype(np.int64)
        total = sum(len(s) for s, _ in hits)
        if total == 0:
            return np.empty(0, np.int64), np.empty(0, np.int64)
        lo, hi = int(los[0]), int(his[-1])
        if total * self.DENSE_SPAN_PER_POSTING > hi - lo:
            # Many postings for the span: sum weights in a dense array over the span (memory 9
            # bytes a clip of the span, no sort). Integers < 2^53 in float64 are exact.
            acc = np.zeros(hi - lo, np.float64)
            hit = np.zeros(hi - lo, bool)
            for s, w in hits:
                check_deadline(deadline)
                if len(s):
                    local = s.astype(np.int64) - lo
                    acc += np.bincount(local, weights=w, minlength=hi - lo)
                    hit[local] = True
            where = np.flatnonzero(hit)
            return where + lo, np.rint(acc[where]).astype(np.int64)
        # A clip may match several terms: sum its weights, exactly, in integers. Pack (seq, w) in
        # one int64 and sort: each term's part is already sorted, so the sort merges runs.
        packed = np.concatenate([(s.astype(np.int64) << 32) | w.astype(np.int64) for s, w in hits])
        packed.sort(kind="stable")
        check_deadline(deadline)
        seqs = packed >> 32
        first = np.flatnonzero(np.concatenate(([True], seqs[1:] != seqs[:-1])))
        return seqs[first], np.add.reduceat(packed & 0xFFFFFFFF, first)

    def search(
        self,
        terms: Sequence[int],
        shown: ClipFilter,
        after: tuple[int, int] | None,
        limit: int,
        deadline: float | None = None,
    ) -> list[ClipRow]:
        """One page of the top clips by BM25 over `terms` (then by seq) that `shown` admits.
        `after` = (score units, seq) of the last clip already seen."""
        if not terms or shown.empty:
            return []
        seqs, w = self._matches(terms, shown, deadline)
        # One int64 key orders by (score desc, seq asc): scores < 2^31, seq < 2^31.
        key = (np.int64(2**31) - w) * np.int64(2**31) + seqs
        if after is not None:
            key = key[key > (2**31 - after[0]) * 2**31 + after[1]]
        if len(key) > limit:
            key = np.partition(key, limit - 1)[:limit]
        key = np.sort(key)
        return self._rows_by_seq(key % 2**31, 2**31 - key // 2**31)

    def clip(self, clip_id: str, sources: Sequence[str] | None = None) -> ClipRow | None:
        """The clip, or None if there is none with this id among `sources` (None: any source).

        A clip of a source not in `sources` is a miss on the same path as an unknown id: the
        binary search runs either way and the row is read only for a visible clip, so neither
        the answer nor its cost tells a hidden clip from one that does not exist.
        """
        i = bisect.bisect_left(self._ids, clip_id)
        found = i < len(self._ids) and self._ids[i] == clip_id
        seq = self._id_seq[i].as_py() if found else 0
        if sources is not None and found:
            found = SOURCE_IDS[int(self._src[seq])] in sources
        return self._rows_by_seq([seq])[0] if found else None
