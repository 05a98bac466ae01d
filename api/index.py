"""The serving index: a DuckDB file built from the warehouse, holding clips and a BM25 text index.

<data-dir>/api/index-<fingerprint>.duckdb, where the fingerprint hashes the warehouse files it was
built from, so a changed warehouse gets a new index and the old one is never half-overwritten.

- `clips`: one row per primitive, physically sorted by `seq` = order of (source, task, actor,
  recording, t_start), so filters on source/task prune row groups by their min/max statistics and
  `ORDER BY seq LIMIT n` stops early. `clip_id` is the primitive id in URL-safe base64.
- Text: the DuckDB fts extension (porter stemmer, English stop words) indexes each distinct
  (label, objects) text; `postings` expands its terms to clips with the filter columns and the
  clip's BM25 weight per term (Lucene idf; k1=1.2, b=0.75), sorted by term, so a query reads only
  its terms' rows. Weights are integers (1e-6 units): sums are exact in any order, which keeps
  ranking, and so cursors, stable.
"""

from __future__ import annotations

import base64
import hashlib
import json
import os
import threading
import uuid
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import duckdb
import duckdb_extension_fts

from openego_assets import warehouse
from openego_assets.licenses import LICENSES
from schemas.records import LicenseInfo

INDEX_FORMAT = 1
BM25_K1 = 1.2
BM25_B = 0.75
WEIGHT_SCALE = 1_000_000
_INPUT_TABLES = ("recordings", "primitives", "license_manifest")

FTS_EXTENSION = (
    Path(duckdb_extension_fts.__file__).resolve().parent
    / "extensions"
    / f"v{duckdb.__version__}"
    / "fts.duckdb_extension"
)


def encode_clip_id(primitive_id: str) -> str:
    return base64.urlsafe_b64encode(primitive_id.encode("utf-8")).decode("ascii").rstrip("=")


def decode_clip_id(clip_id: str) -> str | None:
    """The primitive id of a clip id, or None if it is not one we could have issued."""
    try:
        raw = base64.urlsafe_b64decode(clip_id + "=" * (-len(clip_id) % 4))
        text = raw.decode("utf-8")
    except (ValueError, UnicodeDecodeError):
        return None
    return text if encode_clip_id(text) == clip_id else None


def index_dir(data_dir: str | Path) -> Path:
    return Path(data_dir) / "api"


def warehouse_fingerprint(data_dir: str | Path) -> str:
    """Hash of the index's input files (path, size, mtime) and the index format."""
    h = hashlib.sha256(f"format={INDEX_FORMAT}".encode())
    for table in _INPUT_TABLES:
        base = warehouse.table_dir(data_dir, table)
        for f in sorted(base.glob("source=*/*.parquet")):
            st = f.stat()
            h.update(f"{f.relative_to(base)}|{st.st_size}|{st.st_mtime_ns}\n".encode())
    return h.hexdigest()[:20]


def index_path(data_dir: str | Path, fingerprint: str) -> Path:
    return index_dir(data_dir) / f"index-{fingerprint}.duckdb"


def load_fts(con: duckdb.DuckDBPyConnection) -> None:
    if not FTS_EXTENSION.exists():
        raise RuntimeError(f"{FTS_EXTENSION}: the duckdb-extension-fts package lacks the fts extension")
    con.execute(f"LOAD '{FTS_EXTENSION}'")


def _build_sql(data_dir: str | Path) -> list[str]:
    src = {t: warehouse.view_source_sql(data_dir, t) for t in _INPUT_TABLES}
    k1, b, scale = BM25_K1, BM25_B, WEIGHT_SCALE
    return [
        f"CREATE TEMP TABLE recs AS SELECT recording_id, any_value(task) AS task FROM {src['recordings']} "
        "GROUP BY recording_id",
        "CREATE TABLE tasks AS SELECT (row_number() OVER (ORDER BY task) - 1)::INTEGER AS task_id, task "
        "FROM (SELECT DISTINCT task FROM recs WHERE task IS NOT NULL)",
        f"""CREATE TEMP TABLE prims AS
            SELECT p.primitive_id, p.recording_id, split_part(p.recording_id, '/', 1) AS source,
                   r.task, t.task_id, p.actor, p.label, coalesce(p.objects, []) AS objects,
                   array_to_string(coalesce(p.objects, []), ' ') AS objects_text, p.t_start, p.t_end
            FROM {src["primitives"]} p LEFT JOIN recs r USING (recording_id)
            LEFT JOIN tasks t ON t.task = r.task
            QUALIFY row_number() OVER (PARTITION BY p.primitive_id ORDER BY p.t_start) = 1""",
        "CREATE TABLE texts AS SELECT (row_number() OVER (ORDER BY label, objects_text))::INTEGER AS text_id, "
        "label, objects_text FROM (SELECT DISTINCT label, objects_text FROM prims)",
        """CREATE TABLE clips AS
            SELECT (row_number() OVER (ORDER BY source, task_id NULLS LAST, actor, recording_id, t_start,
                    primitive_id) - 1)::INTEGER AS seq,
                   replace(replace(rtrim(to_base64(encode(primitive_id)), '='), '+', '-'), '/', '_')
                     AS clip_id,
                   primitive_id, recording_id, source, task, task_id, actor, label, objects, t_start, t_end,
                   x.text_id
            FROM prims JOIN texts x USING (label, objects_text)
            ORDER BY seq""",
        "PRAGMA create_fts_index('texts', 'text_id', 'label', 'objects_text', stemmer = 'porter', "
        "stopwords = 'english', ignore = '(\\.|[^a-z0-9])+', strip_accents = 1, lower = 1, overwrite = 1)",
        """CREATE TEMP TABLE text_terms AS
            SELECT d.name AS text_id, t.termid::INTEGER AS termid, count(*)::INTEGER AS tf, any_value(d.len) AS len
            FROM fts_main_texts.terms t JOIN fts_main_texts.docs d USING (docid) GROUP BY ALL""",
        """CREATE TEMP TABLE doc_len AS
            SELECT c.seq, coalesce(d.len, 0) AS len FROM clips c
            LEFT JOIN fts_main_texts.docs d ON d.name = c.text_id""",
        "CREATE TABLE bm25_stats AS SELECT count(*) AS num_docs, coalesce(avg(len), 0) AS avgdl FROM doc_len",
        """CREATE TEMP TABLE raw_postings AS
            SELECT tt.termid, c.seq, tt.tf, tt.len, c.source, c.task_id, c.actor
            FROM clips c JOIN text_terms tt USING (text_id)""",
        "CREATE TABLE term_df AS SELECT termid, count(*) AS df FROM raw_postings GROUP BY termid",
        f"""CREATE TABLE postings AS
            SELECT p.termid, p.seq, p.source, p.task_id, p.actor,
                   round({scale} * ln(1 + (s.num_docs - f.df + 0.5) / (f.df + 0.5))
                         * p.tf * ({k1} + 1) / (p.tf + {k1} * (1 - {b} + {b} * p.len / s.avgdl)))::INTEGER
                     AS w
            FROM raw_postings p JOIN term_df f USING (termid), bm25_stats s
            ORDER BY p.termid, p.seq""",
        "DROP TABLE fts_main_texts.terms",
        "CREATE INDEX clips_clip_id ON clips (clip_id)",
        "CREATE INDEX clips_seq ON clips (seq)",
    ]


def _licenses_table(data_dir: str | Path) -> list[LicenseInfo]:
    """License facts: the warehouse's license_manifest where it has a source, else LICENSES."""
    merged = dict(LICENSES)
    table = warehouse.read_table(data_dir, "license_manifest")
    for row in table.to_pylist():
        merged[row["source"]] = LicenseInfo(**{k: ("" if v is None else v) for k, v in row.items()})
    return [merged[s] for s in sorted(merged)]


def build_index(
    data_dir: str | Path, *, force: bool = False, memory_limit: str = "2GB", threads: int = 2
) -> Path:
    """Build (or reuse) the serving index for the warehouse as it is now; returns its path."""
    fp = warehouse_fingerprint(data_dir)
    final = index_path(data_dir, fp)
    if final.exists() and not force:
        return final
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = final.with_name(f".tmp-{uuid.uuid4().hex[:8]}-{final.name}")
    con = duckdb.connect(str(tmp), config={"memory_limit": memory_limit, "threads": threads})
    try:
        con.execute(f"SET temp_directory = '{final.parent / '.duckdb_tmp'}'")
        con.execute("SET preserve_insertion_order = true")
        load_fts(con)
        for stmt in _build_sql(data_dir):
            con.execute(stmt)
        lic = _licenses_table(data_dir)
        con.execute(
            "CREATE TABLE licenses (source VARCHAR, info VARCHAR)",
        )
        con.executemany("INSERT INTO licenses VALUES (?, ?)", [(x.source, x.model_dump_json()) for x in lic])
        con.execute("CREATE TABLE meta (key VARCHAR, value VARCHAR)")
        con.executemany(
            "INSERT INTO meta VALUES (?, ?)", [("fingerprint", fp), ("format", str(INDEX_FORMAT))]
        )
        con.execute("CHECKPOINT")
    except BaseException:
        con.close()
        tmp.unlink(missing_ok=True)
        raise
    con.close()
    os.replace(tmp, final)
    for old in final.parent.glob("index-*.duckdb"):
        if old != final:
            old.unlink(missing_ok=True)  # open readers keep their inode
    return final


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
    score_units: int | None = None  # BM25 score in 1e-6 units (text search only)

    @property
    def score(self) -> float | None:
        return None if self.score_units is None else self.score_units / WEIGHT_SCALE


_CLIP_COLS = "seq, clip_id, primitive_id, recording_id, source, task, actor, label, objects, t_start, t_end"


@dataclass(frozen=True)
class ClipFilter:
    """Server-side filter: every value becomes a bound parameter, never SQL text."""

    sources: Sequence[str]
    task_ids: Sequence[int] | None = None  # None: any task
    actor: str | None = None

    def where(self, source_col: str = "source") -> tuple[str, list]:
        clauses = [f"{source_col} IN ({', '.join('?' * len(self.sources))})"]
        params: list = list(self.sources)
        if self.task_ids is not None:
            clauses.append(f"task_id IN ({', '.join('?' * len(self.task_ids))})")
            params += list(self.task_ids)
        if self.actor is not None:
            clauses.append("actor = ?")
            params.append(self.actor)
        return " AND ".join(clauses), params

    @property
    def empty(self) -> bool:
        return not self.sources or (self.task_ids is not None and not self.task_ids)


class ClipIndex:
    """Read-only queries on one index file; one DuckDB cursor per thread."""

    def __init__(self, path: str | Path, *, memory_limit: str = "1GB", threads: int = 2):
        self.path = Path(path)
        self._con = duckdb.connect(
            str(self.path), read_only=True, config={"memory_limit": memory_limit, "threads": threads}
        )
        load_fts(self._con)
        self._local = threading.local()
        meta = dict(self._con.execute("SELECT key, value FROM meta").fetchall())
        self.fingerprint: str = meta["fingerprint"]
        self.licenses: dict[str, LicenseInfo] = {
            s: LicenseInfo(**json.loads(j))
            for s, j in self._con.execute("SELECT source, info FROM licenses").fetchall()
        }
        self.tasks: dict[str, int] = dict(self._con.execute("SELECT task, task_id FROM tasks").fetchall())

    def _cur(self) -> duckdb.DuckDBPyConnection:
        cur = getattr(self._local, "cur", None)
        if cur is None:
            cur = self._con.cursor()
            load_fts(cur)
            self._local.cur = cur
        return cur

    def close(self) -> None:
        self._con.close()

    def task_ids(self, pattern: str) -> list[int]:
        """Tasks whose name contains `pattern`, case-insensitively (in Python: no SQL involved)."""
        p = pattern.casefold()
        return sorted(i for t, i in self.tasks.items() if p in t.casefold())

    def term_ids(self, text: str) -> list[int]:
        """The index's term ids of the query's stemmed, stop-word-free words."""
        rows = (
            self._cur()
            .execute(
                "SELECT DISTINCT d.termid FROM fts_main_texts.dict d WHERE d.term IN "
                "(SELECT stem(unnest(fts_main_texts.tokenize(?)), 'porter'))",
                [text],
            )
            .fetchall()
        )
        return sorted(int(r[0]) for r in rows)

    @staticmethod
    def _rows(rows: list[tuple], scores: Mapping[int, int] | None = None) -> list[ClipRow]:
        return [ClipRow(*r, score_units=None if scores is None else scores[r[0]]) for r in rows]

    def list_clips(self, flt: ClipFilter, after_seq: int | None, limit: int) -> list[ClipRow]:
        if flt.empty:
            return []
        where, params = flt.where()
        if after_seq is not None:
            where += " AND seq > ?"
            params.append(after_seq)
        rows = (
            self._cur()
            .execute(f"SELECT {_CLIP_COLS} FROM clips WHERE {where} ORDER BY seq LIMIT ?", [*params, limit])
            .fetchall()
        )
        return self._rows(rows)

    def count_clips(self, flt: ClipFilter) -> int:
        if flt.empty:
            return 0
        where, params = flt.where()
        return int(self._cur().execute(f"SELECT count(*) FROM clips WHERE {where}", params).fetchone()[0])

    def search_clips(
        self, terms: Sequence[int], flt: ClipFilter, after: tuple[int, int] | None, limit: int
    ) -> list[ClipRow]:
        """Top clips by BM25 over `terms`, then by seq; `after` = (score units, seq) of the last seen."""
        if flt.empty or not terms:
            return []
        where, params = flt.where()
        term_in = ", ".join("?" * len(terms))
        having, hparams = "", []
        if after is not None:
            having = "HAVING sum(w) < ? OR (sum(w) = ? AND seq > ?)"
            hparams = [after[0], after[0], after[1]]
        cur = self._cur()
        top = cur.execute(
            f"SELECT seq, sum(w)::BIGINT AS score FROM postings WHERE termid IN ({term_in}) AND {where} "
            f"GROUP BY seq {having} ORDER BY score DESC, seq LIMIT ?",
            [*terms, *params, *hparams, limit],
        ).fetchall()
        if not top:
            return []
        scores = {int(s): int(w) for s, w in top}
        seqs = [s for s, _ in top]
        rows = cur.execute(
            f"SELECT {_CLIP_COLS} FROM clips WHERE seq IN ({', '.join('?' * len(seqs))})", seqs
        ).fetchall()
        rank = {s: i for i, s in enumerate(seqs)}
        rows.sort(key=lambda r: rank[r[0]])
        return self._rows(rows, scores)

    def count_search(self, terms: Sequence[int], flt: ClipFilter) -> int:
        if flt.empty or not terms:
            return 0
        where, params = flt.where()
        term_in = ", ".join("?" * len(terms))
        sql = f"SELECT count(DISTINCT seq) FROM postings WHERE termid IN ({term_in}) AND {where}"
        return int(self._cur().execute(sql, [*terms, *params]).fetchone()[0])

    def clip(self, clip_id: str) -> ClipRow | None:
        rows = self._cur().execute(f"SELECT {_CLIP_COLS} FROM clips WHERE clip_id = ?", [clip_id]).fetchall()
        return self._rows(rows)[0] if rows else None
