"""Builds the serving index from the warehouse (DuckDB + fts), into a new folder swapped in whole.

The layout it writes is described in api/index_format.py; api/index.py serves it.
"""

from __future__ import annotations

import hashlib
import logging
import shutil
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import duckdb
import numpy as np
import pyarrow as pa

from api.clip_ids import clip_id_sql
from api.gating import license_facts
from api.index_format import CLIP_COLUMNS, INDEX_FORMAT, index_path, load_fts
from api.locks import build_lock
from openego_assets import storage, warehouse
from openego_assets.atomic import replace_dir, temp_dir_for
from schemas.sources import ACTORS, SOURCE_IDS

log = logging.getLogger("openego.api.index_build")
_INPUT_TABLES = ("recordings", "primitives", "license_manifest", "tasks", "primitive_scores")


def _input_files_hash(data_dir: str | Path, salt: str, source: str | None) -> str:
    """Hash of the input files' signatures (path, size, and mtime where local) of all sources or one."""
    h = hashlib.sha256(salt.encode())
    for table in _INPUT_TABLES:
        for f in warehouse.table_files(data_dir, table, source):
            h.update(f"{table}|{warehouse.file_signature(data_dir, f)}\n".encode())
    return h.hexdigest()[:20]


def warehouse_fingerprint(data_dir: str | Path) -> str:
    """Hash of the index's input files and the index format."""
    return _input_files_hash(data_dir, f"format={INDEX_FORMAT}", None)


def source_fingerprints(data_dir: str | Path) -> dict[str, str]:
    """Per source, the hash of its input files: what a cursor of a key seeing it is bound to."""
    return {src: _input_files_hash(data_dir, f"format={INDEX_FORMAT}|{src}", src) for src in SOURCE_IDS}


def _build_sql(data_dir: str | Path) -> list[str]:
    src = {t: warehouse.view_source_sql(data_dir, t) for t in _INPUT_TABLES}
    return [
        f"""CREATE TEMP TABLE recs AS
            SELECT recording_id, any_value(task) AS task, split_part(recording_id, '/', 1) AS source,
                   (row_number() OVER (ORDER BY recording_id))::INTEGER AS rec_ord
            FROM {src["recordings"]} GROUP BY recording_id""",
        # One id per (source, task): what a task filter matches in one source never depends on
        # another source's recordings (which a key may not see).
        "CREATE TABLE tasks AS SELECT (row_number() OVER (ORDER BY source, task) - 1)::INTEGER AS task_id, "
        "source, task FROM (SELECT DISTINCT source, task FROM recs WHERE task IS NOT NULL)",
        # What the `task` filter matches, per task id: the recordings' task as stored, and the
        # tasks table's normalized text and the source's own id and name (issue 12).
        f"""CREATE TABLE task_names AS
            SELECT DISTINCT t.task_id, n.name
            FROM recs r JOIN tasks t ON t.task = r.task AND t.source = r.source
            JOIN (SELECT recording_id, unnest([task_text, source_task_id, source_task_name]) AS name
                  FROM {src["tasks"]}) n USING (recording_id)
            WHERE n.name IS NOT NULL""",
        f"CREATE TABLE source_codes AS SELECT * FROM (VALUES {_codes(SOURCE_IDS)}) v(code, source)",
        f"CREATE TABLE actor_codes AS SELECT * FROM (VALUES {_codes(ACTORS)}) v(code, actor)",
        # Integer sort keys: sorting 3.4M rows by numbers is much cheaper than by strings.
        f"""CREATE TEMP TABLE prims AS
            SELECT p.primitive_id, p.recording_id, split_part(p.recording_id, '/', 1) AS source,
                   r.task, t.task_id, p.actor, p.label, coalesce(p.objects, []) AS objects,
                   array_to_string(coalesce(p.objects, []), ' ') AS objects_text, p.t_start, p.t_end,
                   coalesce(s.t_start_refined, p.t_start) AS t_start_refined,
                   coalesce(s.t_end_refined, p.t_end) AS t_end_refined,
                   sc.code AS src, ac.code AS act, coalesce(r.rec_ord, 0) AS rec_ord,
                   -- 64-bit text key: two different texts colliding has probability ~n^2/2^65
                   hash(p.label, array_to_string(coalesce(p.objects, []), ' ')) AS text_id
            FROM {src["primitives"]} p LEFT JOIN recs r USING (recording_id)
            LEFT JOIN {src["primitive_scores"]} s
              ON s.primitive_id = p.primitive_id AND s.recording_id = p.recording_id
            LEFT JOIN tasks t ON t.task = r.task AND t.source = r.source
            JOIN source_codes sc ON sc.source = split_part(p.recording_id, '/', 1)
            JOIN actor_codes ac ON ac.actor = p.actor""",
        "CREATE TABLE texts AS SELECT text_id, any_value(label) AS label, any_value(objects_text) AS objects_text "
        "FROM prims GROUP BY text_id",
        # One sort; row_number() OVER () numbers the rows in that order (checked below by `runs`).
        f"""CREATE TABLE clips AS
            SELECT (row_number() OVER () - 1)::INTEGER AS seq, * FROM (
              SELECT {clip_id_sql("primitive_id")} AS clip_id,
                     primitive_id, recording_id, source, task, task_id, actor, label, objects, t_start,
                     t_end, t_start_refined, t_end_refined, text_id, src, act
              FROM prims ORDER BY src, task_id NULLS LAST, act, rec_ord, t_start, primitive_id)""",
        "PRAGMA create_fts_index('texts', 'text_id', 'label', 'objects_text', stemmer = 'porter', "
        "stopwords = 'english', ignore = '(\\.|[^a-z0-9])+', strip_accents = 1, lower = 1, overwrite = 1)",
        """CREATE TEMP TABLE text_terms AS
            SELECT d.name AS text_id, t.termid::INTEGER AS termid, count(*)::INTEGER AS tf, any_value(d.len) AS len
            FROM fts_main_texts.terms t JOIN fts_main_texts.docs d USING (docid) GROUP BY ALL""",
        """CREATE TEMP TABLE doc_len AS
            SELECT c.seq, coalesce(d.len, 0) AS len FROM clips c
            LEFT JOIN fts_main_texts.docs d ON d.name = c.text_id""",
        # Per source, never global: a query combines the statistics of the sources it may see.
        """CREATE TABLE bm25_stats AS
            SELECT c.src, count(*)::BIGINT AS num_docs, coalesce(sum(d.len), 0)::BIGINT AS sum_len
            FROM clips c JOIN doc_len d USING (seq) GROUP BY c.src""",
        """CREATE TEMP TABLE raw_postings AS
            SELECT tt.termid, c.seq, tt.tf, tt.len, c.src, c.task_id, c.act
            FROM clips c JOIN text_terms tt USING (text_id)""",
        "CREATE TABLE term_df AS SELECT termid, src, count(*)::BIGINT AS df FROM raw_postings GROUP BY ALL",
        "CREATE TABLE tf_len_codes AS SELECT (row_number() OVER (ORDER BY tf, len) - 1)::INTEGER AS code, "
        "tf, len FROM (SELECT DISTINCT tf, len FROM raw_postings)",
        """CREATE TABLE postings AS
            SELECT p.termid, p.seq, p.src, p.task_id, p.act, p.tf, p.len, k.code
            FROM raw_postings p JOIN tf_len_codes k USING (tf, len)
            ORDER BY p.termid, p.seq""",
        "DROP TABLE fts_main_texts.terms",
        # Each (source, task, actor) is one contiguous run of seq: the filter index.
        """CREATE TABLE runs AS
            SELECT src, task_id, act, min(seq) AS lo, max(seq) + 1 AS hi, count(*) AS n
            FROM clips GROUP BY ALL ORDER BY lo""",
    ]


def _scalar(con: duckdb.DuckDBPyConnection, sql: str) -> Any:
    """The one value of an aggregate query (which always returns exactly one row)."""
    row = con.execute(sql).fetchone()
    assert row is not None
    return row[0]


def _codes(values: Sequence[str]) -> str:
    # Our own constants (source and actor ids), not client input.
    return ", ".join(f"({i}, '{v}')" for i, v in enumerate(values))


def build_index(
    data_dir: str | Path, *, force: bool = False, memory_limit: str = "3GB", threads: int = 2
) -> Path:
    """Build (or reuse) the serving index folder for the warehouse as it is now; returns its path."""
    fp = warehouse_fingerprint(data_dir)
    final = index_path(data_dir, fp)
    if (final / "index.duckdb").exists() and not force:
        return final
    # One builder at a time across worker processes; a waiter finds the winner's folder.
    with build_lock(final.parent / ".build.lock"):
        if (final / "index.duckdb").exists() and not force:
            return final
        return _build(data_dir, fp, final, memory_limit, threads)


def _build(data_dir: str | Path, fp: str, final: Path, memory_limit: str, threads: int) -> Path:
    tmp = temp_dir_for(final)
    con = duckdb.connect(str(tmp / "index.duckdb"), config={"memory_limit": memory_limit, "threads": threads})
    if storage.warehouse_location(data_dir) is not None:
        storage.duckdb_s3_setup(con)  # the warehouse's files are s3:// URLs
    try:
        con.execute(f"SET temp_directory = '{final.parent / '.duckdb_tmp'}'")
        con.execute("SET preserve_insertion_order = true")
        con.execute("SET enable_progress_bar = false")
        load_fts(con)
        for stmt in _build_sql(data_dir):
            t0 = time.perf_counter()
            con.execute(stmt)
            log.debug("%.2f s  %s", time.perf_counter() - t0, " ".join(stmt.split())[:80])
        broken = _scalar(con, "SELECT count(*) FROM runs WHERE n <> hi - lo")
        if broken:
            raise RuntimeError(f"{tmp}: clip order is not grouped by (source, task, actor)")
        lic = license_facts(data_dir)
        con.execute("CREATE TABLE licenses (source VARCHAR, info VARCHAR)")
        con.executemany("INSERT INTO licenses VALUES (?, ?)", [(x.source, x.model_dump_json()) for x in lic])
        con.execute("CREATE TABLE meta (key VARCHAR, value VARCHAR)")
        con.executemany(
            "INSERT INTO meta VALUES (?, ?)",
            [("fingerprint", fp), ("format", str(INDEX_FORMAT))]
            + [(f"source:{s}", v) for s, v in source_fingerprints(data_dir).items()],
        )
        t0 = time.perf_counter()
        _export_serving_arrays(con, tmp)
        log.debug("%.2f s  export serving arrays", time.perf_counter() - t0)
        con.execute("CHECKPOINT")
    except BaseException:
        con.close()
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    con.close()
    replace_dir(tmp, final)
    log.info("built serving index %s", final.name)
    for old in final.parent.glob("index-*"):
        if old != final:
            shutil.rmtree(old, ignore_errors=True)  # open readers keep their mapped files
    return final


def _write_arrow(reader: pa.RecordBatchReader, path: Path) -> None:
    # Uncompressed, so the server maps it and `take` reads only the rows it needs.
    with pa.OSFile(str(path), "wb") as sink, pa.ipc.new_file(sink, reader.schema) as w:
        for batch in reader:
            w.write_batch(batch)


def _export_serving_arrays(con: duckdb.DuckDBPyConnection, out: Path) -> None:
    """What the server maps: clip rows by seq, clip ids sorted, per-clip codes, impact postings."""
    _write_arrow(
        con.execute(f"SELECT {CLIP_COLUMNS} FROM clips ORDER BY seq").to_arrow_reader(65_536),
        out / "clips.arrow",
    )
    _write_arrow(
        con.execute("SELECT clip_id, seq FROM clips ORDER BY clip_id").to_arrow_reader(65_536),
        out / "clip_ids.arrow",
    )
    codes = con.execute("SELECT src, coalesce(task_id, -1) AS task, act FROM clips ORDER BY seq").fetchnumpy()
    np.save(out / "src.npy", np.asarray(codes["src"], np.int8))
    np.save(out / "task.npy", np.asarray(codes["task"], np.int32))
    np.save(out / "act.npy", np.asarray(codes["act"], np.int8))
    post = con.execute("SELECT termid, seq, code FROM postings ORDER BY termid, seq").fetchnumpy()
    termid = np.asarray(post["termid"], np.int64)
    n_terms = int(_scalar(con, "SELECT coalesce(max(termid), -1) + 1 FROM fts_main_texts.dict"))
    np.save(out / "post_offsets.npy", np.searchsorted(termid, np.arange(n_terms + 1)).astype(np.int64))
    np.save(out / "post_seq.npy", np.asarray(post["seq"], np.int32))
    np.save(out / "post_code.npy", np.asarray(post["code"], np.int32))
    n_src = len(SOURCE_IDS)
    df = np.zeros((n_terms, n_src), np.int64)
    rows = con.execute("SELECT termid, src, df FROM term_df").fetchnumpy()
    df[np.asarray(rows["termid"], np.int64), np.asarray(rows["src"], np.int64)] = rows["df"]
    np.save(out / "term_df.npy", df)
    stats = np.zeros((n_src, 2), np.int64)
    rows = con.execute("SELECT src, num_docs, sum_len FROM bm25_stats").fetchnumpy()
    stats[np.asarray(rows["src"], np.int64)] = np.stack([rows["num_docs"], rows["sum_len"]], 1)
    np.save(out / "source_stats.npy", stats)
    codes = con.execute("SELECT tf, len FROM tf_len_codes ORDER BY code").fetchnumpy()
    np.save(out / "tf_len.npy", np.stack([codes["tf"], codes["len"]], 1).astype(np.float64).reshape(-1, 2))
