"""The Parquet warehouse and its DuckDB catalog.

Layout: <data-dir>/warehouse/<table>/source=<id>/shard=<kkk>/part-<n>.parquet for the tables one
ingest shard writes (`SHARDED`: hive partitions by source and shard, see openego_assets/shards.py),
<data-dir>/warehouse/<table>/source=<id>/part-<n>.parquet for the other per-source tables (the
license manifest), <data-dir>/warehouse/<table>/part-<n>.parquet for the unpartitioned ones, and
<data-dir>/openego.duckdb holding one view per table (SQL in sql/). Next to the tables:
`_manifests/source=<id>/shard=<kkk>/manifest.json` (the native files a shard read) and
`_shards.json` (the shard count each source was ingested with).

Every write goes to a temporary folder first and is swapped in by rename, so an interrupted run
leaves the previous partition intact. `publish` swaps several tables' folders of one shard as one
step (a journal makes it all-or-nothing even across a crash) and touches no other shard's files;
the catalog is built in a temporary file and renamed into place, so it is never a lock that
writers share: a process holding the old catalog open keeps reading it.
"""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import signal
import threading
import uuid
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path

import duckdb
import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from openego_assets import remote_warehouse, shards, storage
from openego_assets.arrow_utils import fixed_to_numpy
from openego_assets.atomic import atomic_path, replace_dir
from openego_assets.recording import HandFrames
from schemas.joints import NUM_JOINTS
from schemas.tables import CONFIDENCE_TYPE, TABLES, UNPARTITIONED
from sql import views_sql

HAND_FRAMES_ROW_GROUP = 16_384  # ~10 MB: a recording spans one or two row groups
PARQUET_OPTIONS = dict(compression="zstd", compression_level=3, write_statistics=True)
# hand_frames is 99% float joints: dictionary-encoding or min/max statistics of floats only cost time
# (2.3x slower writes, measured), and byte-stream-split floats compress ~20% smaller. zstd level 1
# writes ~20% faster than level 3 for 1% more bytes (241 vs 239 B/frame, measured).
_JOINT_LEAVES = [f"{h}_joints.list.element.list.element" for h in ("left", "right")] + [
    f"{h}_confidence.list.element" for h in ("left", "right")
]
TABLE_PARQUET_OPTIONS = {
    "hand_frames": dict(
        compression="zstd",
        compression_level=1,
        use_dictionary=["recording_id"],
        write_statistics=["recording_id", "frame_index", "t_s"],
        use_byte_stream_split=_JOINT_LEAVES,
    )
}


# The tables one ingest shard writes: partitioned by source and shard (the rest by source only).
SHARDED: frozenset[str] = frozenset(
    {"recordings", "hand_frames", "primitives", "quarantine", "splits", "tasks", "primitive_scores"}
)


def warehouse_dir(data_dir: str | Path) -> Path:
    return Path(data_dir) / "warehouse"


def table_dir(data_dir: str | Path, table: str) -> Path:
    if table not in TABLES:
        raise KeyError(f"unknown table {table!r}")
    return warehouse_dir(data_dir) / table


def partition_dir(data_dir: str | Path, table: str, source: str) -> Path:
    """A source's folder of a table (for a sharded table: the folder of its shard folders)."""
    return table_dir(data_dir, table) / f"source={source}"


def shard_name(shard: int) -> str:
    return f"shard={shard:03d}"


def shard_dir(data_dir: str | Path, table: str, source: str, shard: int) -> Path:
    if table not in SHARDED:
        raise ValueError(f"table {table} is not sharded")
    return partition_dir(data_dir, table, source) / shard_name(shard)


def _part_glob(table: str) -> str:
    """The part files of a table below its folder."""
    if table in UNPARTITIONED:
        return "*.parquet"
    return "source=*/shard=*/*.parquet" if table in SHARDED else "source=*/*.parquet"


def table_files(
    data_dir: str | Path, table: str, source: str | None = None, shard: int | None = None
) -> list[Path]:  # list[str] of s3:// URLs for a remote warehouse
    """The part files of a table (of one source, of one shard), sorted by path (s3:// URLs when
    the data dir's warehouse is on S3: openego_assets.storage)."""
    loc = storage.warehouse_location(data_dir)
    if loc is not None:
        if table in UNPARTITIONED:
            source = None
        return remote_warehouse.table_files(  # type: ignore[return-value]
            loc, table, source, shard_name(shard) if shard is not None and table in SHARDED else None
        )
    base = table_dir(data_dir, table)
    if source is None:
        return sorted(base.glob(_part_glob(table)))
    d = partition_dir(data_dir, table, source)
    if table not in SHARDED:
        return sorted(d.glob("*.parquet"))
    return sorted(d.glob(f"{shard_name(shard)}/*.parquet" if shard is not None else "shard=*/*.parquet"))


def manifest_path(data_dir: str | Path, source: str, shard: int) -> Path:
    """Where a shard's manifest (the native files its last publish read) lives."""
    return warehouse_dir(data_dir) / "_manifests" / f"source={source}" / shard_name(shard) / "manifest.json"


def read_manifest(data_dir: str | Path, source: str, shard: int) -> dict | None:
    loc = storage.warehouse_location(data_dir)
    if loc is not None:
        return remote_warehouse.get_json(loc, _manifest_rel(source, shard))
    path = manifest_path(data_dir, source, shard)
    return json.loads(path.read_text()) if path.exists() else None


def _manifest_rel(source: str, shard: int) -> str:
    return f"_manifests/source={source}/{shard_name(shard)}/manifest.json"


def catalog_path(data_dir: str | Path) -> Path:
    return Path(data_dir) / "openego.duckdb"


class PartitionWriter:
    """Writes one table partition as numbered part files into a temp folder; `commit` swaps it in.

    For a sharded table, `shard` names the one shard folder it replaces; without `shard` it replaces
    the source's whole folder and files each row under its recording's shard (`shards.recording_shard`),
    which is what writers of a whole source (tests, benches, the sample warehouses) want."""

    def __init__(
        self,
        data_dir: str | Path,
        table: str,
        source: str | None,
        *,
        shard: int | None = None,
        row_group_size: int | None = None,
    ):
        self.schema = TABLES[table]
        self.schema_name = table
        self.data_dir, self.source, self.shard = data_dir, source, shard
        self.parquet_options = TABLE_PARQUET_OPTIONS.get(table, PARQUET_OPTIONS)
        if source is None and table not in UNPARTITIONED:
            raise ValueError(f"table {table} is partitioned by source")
        if shard is not None and table not in SHARDED:
            raise ValueError(f"table {table} is not sharded")
        base = table_dir(data_dir, table)
        self.final = base / f"source={source}" if source is not None else base
        if shard is not None:
            self.final = self.final / shard_name(shard)
        # Route rows by recording to shard folders: a whole source of a sharded table.
        self.routed = table in SHARDED and shard is None
        self.shard_count = shards.shard_count(source) if source is not None else 1
        base.parent.mkdir(parents=True, exist_ok=True)
        tag = f"{source}-{shard}" if shard is not None else f"{source}"
        self.tmp = base.parent / f".tmp-{table}-{tag}-{uuid.uuid4().hex[:8]}"
        self.tmp.mkdir(parents=True)
        self.row_group_size = row_group_size
        self.journaled = False
        self.parts = 0
        self.rows = 0

    def write(self, table: pa.Table) -> None:
        table = table.select(self.schema.names).cast(self.schema)
        if self.routed:
            self._write_routed(table)
            return
        if table.num_rows == 0 and self.parts > 0:
            return
        self._write_part(self.tmp, table)

    def _write_part(self, folder: Path, table: pa.Table) -> None:
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"part-{self.parts:05d}.parquet"
        pq.write_table(table, path, row_group_size=self.row_group_size, **self.parquet_options)
        self.parts += 1
        self.rows += table.num_rows

    def open_part(self) -> PartFile:
        """The next part file, written in pieces (each `write` appends row groups); for parts cut
        where the caller chooses, e.g. at recording boundaries, with bounded memory."""
        if self.routed:
            raise ValueError(f"a whole-source writer of {self.schema_name} routes rows; write them")
        path = self.tmp / f"part-{self.parts:05d}.parquet"
        self.parts += 1
        return PartFile(self, path)

    def _write_routed(self, table: pa.Table) -> None:
        if table.num_rows == 0:
            return
        ids = pc.dictionary_encode(table.column("recording_id")).combine_chunks()
        of_id = np.array(
            [shards.shard_of(r, self.shard_count) if r is not None else 0 for r in ids.dictionary.to_pylist()]
            + [0],  # a row without a recording id (a quarantine entry) goes to shard 0
            dtype=np.int64,
        )
        idx = ids.indices.fill_null(len(of_id) - 1).to_numpy(zero_copy_only=False)
        row_shard = of_id[idx]
        for k in np.unique(row_shard):
            self._write_part(self.tmp / shard_name(int(k)), table.filter(pa.array(row_shard == k)))

    def add_file(self, path: Path, *, checked_rows: int | None = None) -> str:
        """Take a finished Parquet file of this table's schema as the next part, as a hard link
        (a copy across file systems): no decode, no re-encode. Returns the part's file name.
        `checked_rows`: the caller has read the file's footer (schema and row count) already."""
        if self.routed:
            raise ValueError(f"{path}: a whole-source writer of {self.schema_name} routes rows; write them")
        if checked_rows is None:
            meta = pq.read_metadata(path)
            if not meta.schema.to_arrow_schema().equals(self.schema, check_metadata=False):
                raise ValueError(f"{path}: schema differs from the table's")
            checked_rows = meta.num_rows
        dest = self.tmp / f"part-{self.parts:05d}.parquet"
        try:
            os.link(path, dest)
        except OSError:
            shutil.copy2(path, dest)
        self.parts += 1
        self.rows += checked_rows
        return dest.name

    def commit(self) -> int:
        loc = storage.warehouse_location(self.data_dir)
        if loc is not None:  # no rename on S3: upload and name it in a pointer
            _publish_remote(self.data_dir, loc, self.source or "", [self], shard=self.shard, extra=())
            return self.rows
        if self.parts == 0 and not self.routed:
            self.write(self.schema.empty_table())
        self.final.parent.mkdir(parents=True, exist_ok=True)
        replace_dir(self.tmp, self.final)
        return self.rows

    def abort(self) -> None:
        if not self.journaled:
            shutil.rmtree(self.tmp, ignore_errors=True)


class PartFile:
    """One part file of a `PartitionWriter`, open for appending row groups (`open_part`)."""

    def __init__(self, owner: PartitionWriter, path: Path):
        self.owner, self.path, self.rows = owner, path, 0
        self._w = pq.ParquetWriter(path, owner.schema, **owner.parquet_options)

    def write(self, table: pa.Table) -> None:
        table = table.select(self.owner.schema.names).cast(self.owner.schema)
        self._w.write_table(table, row_group_size=self.owner.row_group_size)
        self.rows += table.num_rows
        self.owner.rows += table.num_rows

    def close(self) -> str:
        """Finish the file; returns its name within the partition."""
        self._w.close()
        return self.path.name


@contextmanager
def partition_writer(
    data_dir: str | Path, table: str, source: str | None, **kwargs
) -> Iterator[PartitionWriter]:
    """Context manager: commit on success, discard everything on error."""
    w = PartitionWriter(data_dir, table, source, **kwargs)
    try:
        yield w
    except BaseException:
        w.abort()
        raise
    w.commit()


def write_partition(
    data_dir: str | Path, table: str, source: str | None, rows: pa.Table | Iterable[pa.Table]
) -> int:
    with partition_writer(data_dir, table, source) as w:
        for t in [rows] if isinstance(rows, pa.Table) else rows:
            w.write(t)
    return w.rows


# --- one source's tables published together ---------------------------------------------------


class SourceBusy(RuntimeError):
    """Another process is ingesting the same source into the same warehouse."""


@contextmanager
def _flock(path: Path, *, blocking: bool = True) -> Iterator[None]:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | (0 if blocking else fcntl.LOCK_NB))
    except BlockingIOError:
        os.close(fd)
        raise
    try:
        yield
    finally:
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)


@contextmanager
def source_lock(data_dir: str | Path, source: str, shard: int | None = None) -> Iterator[None]:
    """Held for a whole ingest of one shard of `source` (or a write of the whole source): a second
    ingest of the same shard fails at once instead of mixing; other shards go on in parallel."""
    name = f"{source}-{shard:03d}" if shard is not None else source
    path = warehouse_dir(data_dir) / f".lock-{name}"
    what = f"{source} shard {shard}" if shard is not None else source
    try:
        with _flock(path, blocking=False):
            yield
    except BlockingIOError:
        raise SourceBusy(
            f"{path}: another `openego ingest` of {what} into {data_dir} is running; "
            "wait for it to finish (or stop it) and run this one again"
        ) from None


@contextmanager
def license_lock(data_dir: str | Path, source: str) -> Iterator[None]:
    """Serializes writes of a source's license row (every shard's step may write it; they wait)."""
    with _flock(warehouse_dir(data_dir) / f".lock-license-{source}"):
        yield


class ShardCountChanged(ValueError):
    """The code's shard count of a source differs from the one its warehouse rows were written with."""


def shards_record_path(data_dir: str | Path) -> Path:
    return warehouse_dir(data_dir) / "_shards.json"


def recorded_shard_counts(data_dir: str | Path) -> dict[str, int]:
    loc = storage.warehouse_location(data_dir)
    if loc is not None:
        return remote_warehouse.get_json(loc, "_shards.json") or {}
    path = shards_record_path(data_dir)
    return json.loads(path.read_text()) if path.exists() else {}


def check_shard_count(data_dir: str | Path, source: str, count: int) -> None:
    """Record `count` as the source's shard count on first use; fail loudly if it ever changes.

    A changed count would file the same recording under another shard, leaving its old rows in the
    old one; re-sharding means re-ingesting the whole source."""
    path = shards_record_path(data_dir)
    with _flock(path.with_name(".lock-shards")):
        counts = recorded_shard_counts(data_dir)
        have = counts.get(source)
        if have is None:
            counts[source] = count
            loc = storage.warehouse_location(data_dir)
            if loc is not None:
                remote_warehouse.put_json(loc, "_shards.json", counts)
            else:
                with atomic_path(path) as tmp:
                    tmp.write_text(json.dumps(counts, indent=1, sort_keys=True) + "\n")
        elif have != count:
            raise ShardCountChanged(
                f"{path}: {source} was ingested into {have} shards but the code now splits it into "
                f"{count} (openego_assets/shards.py SHARD_COUNTS); to re-shard, delete the source's rows "
                f"(rm -r {warehouse_dir(data_dir)}/*/source={source} "
                f'{warehouse_dir(data_dir)}/_manifests/source={source}), remove "{source}" from '
                f"{path.name}, and ingest all of its shards again (`openego ingest --source {source} "
                "--root ...`); or keep the count at the recorded one"
            )


@contextmanager
def signals_deferred() -> Iterator[None]:
    """SIGINT/SIGTERM that arrive inside the block take effect when it ends (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    got: list[int] = []
    sigs = (signal.SIGINT, signal.SIGTERM)
    old = {s: signal.getsignal(s) for s in sigs}
    for s in sigs:
        signal.signal(s, lambda signum, frame: got.append(signum))
    try:
        yield
    finally:
        for s in sigs:
            signal.signal(s, old[s])
        for first in got[:1]:
            signal.raise_signal(first)  # the handler that was in place before decides what happens


def _journal_path(data_dir: str | Path, name: str) -> Path:
    return warehouse_dir(data_dir) / f".publish-{name}.json"


def _apply_journal(journal: Path) -> None:
    """Finish a publish whose journal was written: every temp folder becomes its partition, and a
    move without a temp folder ("" : a shard left with no rows) removes the partition.

    Idempotent: a move already done is skipped, so a crash during recovery is recovered too."""
    moves = json.loads(journal.read_text())["moves"]
    for tmp, final, old in moves:
        final_p, old_p = Path(final), Path(old)
        if not tmp:
            if final_p.exists() and not old_p.exists():
                os.rename(final_p, old_p)
            continue
        tmp_p = Path(tmp)
        if not tmp_p.exists():
            continue  # moved in already
        final_p.parent.mkdir(parents=True, exist_ok=True)
        if final_p.exists() and not old_p.exists():
            os.rename(final_p, old_p)
        os.rename(tmp_p, final_p)
    journal.unlink()
    for _, _, old in moves:
        shutil.rmtree(old, ignore_errors=True)


def recover(data_dir: str | Path, source: str | None = None) -> list[str]:
    """Complete publishes that a killed process left half done (all of them, or one source's
    shards). Returns the names of the journals completed (<source>-<kkk>, or <source>)."""
    base = warehouse_dir(data_dir)
    done: list[str] = []
    journals: list[Path] = []
    if storage.warehouse_location(data_dir) is not None:
        return done  # a remote publish has no journal: its pointer PUT is the one atomic step
    if base.exists():
        if source:
            journals = sorted(base.glob(f".publish-{source}.json")) + sorted(
                base.glob(f".publish-{source}-*.json")
            )
        else:
            journals = sorted(base.glob(".publish-*.json"))
    for journal in journals:
        name = journal.name[len(".publish-") : -len(".json")]
        with _flock(base / f".journal-{name}"):
            if journal.exists():
                _apply_journal(journal)
                done.append(name)
    return done


def publish(
    data_dir: str | Path,
    source: str,
    writers: list[PartitionWriter],
    *,
    shard: int | None = None,
    extra: Iterable[tuple[Path, Path]] = (),
) -> dict[str, int]:
    """Swap in one shard's (or source's) finished partitions of several tables as one step.

    Every writer's temp folder is complete before this is called; `extra` are more (temp folder,
    final folder) pairs to swap with them (the shard's manifest). With `shard`, a writer that holds
    no rows removes that shard's folder of its table instead of leaving an empty file. A journal
    naming the moves is written first (fsynced), then the renames run with SIGINT/SIGTERM
    deferred; a process killed anyway is completed by `recover`, which every later publish and
    catalog refresh runs first. Readers therefore see each shard wholly old or wholly new, never a
    mix of its tables, and no other shard's files are touched."""
    loc = storage.warehouse_location(data_dir)
    if loc is not None:
        return _publish_remote(data_dir, loc, source, writers, shard=shard, extra=extra)
    base = warehouse_dir(data_dir)
    moves = []
    for w in writers:
        old = w.final.with_name(f".old-{w.final.name}-{uuid.uuid4().hex[:8]}")
        if shard is not None and w.rows == 0:
            shutil.rmtree(w.tmp, ignore_errors=True)
            moves.append(["", str(w.final), str(old)])
            continue
        if w.parts == 0:
            w.write(w.schema.empty_table())
        moves.append([str(w.tmp), str(w.final), str(old)])
    for tmp_dir, final in extra:
        old = final.with_name(f".old-{final.name}-{uuid.uuid4().hex[:8]}")
        moves.append([str(tmp_dir), str(final), str(old)])
    name = f"{source}-{shard:03d}" if shard is not None else source
    journal = _journal_path(data_dir, name)
    with signals_deferred(), _flock(base / f".journal-{name}"):
        tmp = journal.with_name(journal.name + f".tmp-{uuid.uuid4().hex[:8]}")
        with open(tmp, "w") as f:
            json.dump({"source": source, "shard": shard, "moves": moves}, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, journal)
        for w in writers:
            w.journaled = True  # from here on the journal owns the temp folders: never aborted
        _apply_journal(journal)
    return {w.schema_name: w.rows for w in writers}


def _publish_remote(
    data_dir: str | Path,
    loc: storage.S3Location,
    source: str,
    writers: list[PartitionWriter],
    *,
    shard: int | None,
    extra: Iterable[tuple[Path, Path]],
) -> dict[str, int]:
    """`publish` to an S3 warehouse: the same folders, uploaded then named by one pointer PUT."""
    base = warehouse_dir(data_dir)
    folders: dict[str, list[Path]] = {}
    for w in writers:
        if w.parts == 0 and not (shard is not None and w.rows == 0):
            w.write(w.schema.empty_table())
        final = w.final.relative_to(base).as_posix()
        if w.routed:  # a whole-source writer of a sharded table: one folder per shard written
            for k in range(w.shard_count):
                sub = w.tmp / shard_name(k)
                folders[f"{final}/{shard_name(k)}"] = sorted(sub.glob("*.parquet")) if sub.is_dir() else []
        else:
            folders[final] = [] if shard is not None and w.rows == 0 else sorted(w.tmp.glob("*.parquet"))
    uploads = [
        (f, f"{final.relative_to(base).as_posix()}/{f.relative_to(tmp_dir).as_posix()}")
        for tmp_dir, final in extra
        for f in sorted(Path(tmp_dir).rglob("*"))
        if f.is_file()
    ]
    name = f"{source}-{shard:03d}" if shard is not None else source
    if not writers:
        name = f"_extra-{name}"
    elif all(w.schema_name in UNPARTITIONED for w in writers):
        name = f"_unpartitioned-{writers[0].schema_name}"
    try:
        with signals_deferred():
            remote_warehouse.publish(loc, name, folders, uploads)
    finally:
        for w in writers:
            shutil.rmtree(w.tmp, ignore_errors=True)
        for tmp_dir, _ in extra:
            shutil.rmtree(tmp_dir, ignore_errors=True)
    return {w.schema_name: w.rows for w in writers}


def read_parquet(f: str | Path, **kwargs) -> pa.Table:
    """One part file (a local path or an s3:// URL from `table_files`) as an Arrow table."""
    if isinstance(f, str) and f.startswith("s3://"):
        return pq.read_table(f[len("s3://") :], filesystem=storage.s3_filesystem(), **kwargs)
    return pq.read_table(f, **kwargs)


def parquet_file(f: str | Path, **kwargs) -> pq.ParquetFile:
    """A part file opened for streaming (row groups read as they are asked for)."""
    if isinstance(f, str) and f.startswith("s3://"):
        return pq.ParquetFile(storage.s3_filesystem().open_input_file(f[len("s3://") :]), **kwargs)
    return pq.ParquetFile(f, **kwargs)


def file_signature(data_dir: str | Path, f: str | Path) -> str:
    """What changes when a part file does, independent of where the data dir is: its path below
    the warehouse, plus size and mtime where local. A remote part's name carries its publish id
    and is never rewritten (remote_warehouse.publish), so its path alone says it: no request per
    file on the serving's change checks."""
    if isinstance(f, str) and f.startswith("s3://"):
        loc = storage.warehouse_location(data_dir)
        return f[len(loc.uri) :].lstrip("/") if loc is not None and f.startswith(loc.uri) else f
    st = Path(f).stat()
    rel = Path(f).resolve().relative_to(warehouse_dir(data_dir).resolve()).as_posix()
    return f"{rel}|{st.st_size}|{st.st_mtime_ns}"


def read_table(
    data_dir: str | Path,
    table: str,
    sources: Iterable[str] | None = None,
    *,
    shard: int | None = None,
) -> pa.Table:
    """Read a warehouse table (all partitions, those of `sources`, or one shard of them) with the
    canonical schema."""
    schema = TABLES[table]
    if table in UNPARTITIONED or sources is None:
        files = table_files(data_dir, table)
    else:
        files = [f for src in sorted(set(sources)) for f in table_files(data_dir, table, src, shard)]
    parts = [read_parquet(f, schema=schema) for f in files]
    return pa.concat_tables(parts) if parts else schema.empty_table()


# --- hand frames <-> Arrow -------------------------------------------------------------------


def _joints_array(j: np.ndarray) -> pa.FixedSizeListArray:
    flat = pa.array(np.ascontiguousarray(j, np.float32).reshape(-1), pa.float32())
    return pa.FixedSizeListArray.from_arrays(pa.FixedSizeListArray.from_arrays(flat, 3), NUM_JOINTS)


def _visible_array(v: np.ndarray) -> pa.FixedSizeListArray:
    return pa.FixedSizeListArray.from_arrays(pa.array(np.ascontiguousarray(v, bool).reshape(-1)), NUM_JOINTS)


def _confidence_array(c: np.ndarray | None, n: int) -> pa.Array:
    if c is None:
        return pa.nulls(n, CONFIDENCE_TYPE)
    flat = pa.array(np.ascontiguousarray(c, np.float32).reshape(-1), pa.float32())
    return pa.FixedSizeListArray.from_arrays(flat, NUM_JOINTS)


def hand_frames_to_arrow(recording_id: str, frames: HandFrames) -> pa.Table:
    n = len(frames)
    ts = frames.source_ts_ns
    return pa.Table.from_arrays(
        [
            pa.repeat(pa.scalar(recording_id, pa.string()), n),
            pa.array(np.arange(n, dtype=np.int32)),
            pa.array(np.asarray(frames.t_s, np.float64)),
            pa.array(ts.astype(np.int64), pa.int64()) if ts is not None else pa.nulls(n, pa.int64()),
            _joints_array(frames.left_joints),
            _joints_array(frames.right_joints),
            _visible_array(frames.left_visible),
            _visible_array(frames.right_visible),
            _confidence_array(frames.left_confidence, n),
            _confidence_array(frames.right_confidence, n),
        ],
        schema=TABLES["hand_frames"],
    )


def hand_frames_from_arrow(table: pa.Table) -> HandFrames:
    """Arrow rows of one recording (sorted by frame_index) -> HandFrames."""
    ts = table.column("source_ts_ns")
    return HandFrames(
        t_s=table.column("t_s").to_numpy(),
        left_joints=fixed_to_numpy(table.column("left_joints"), (NUM_JOINTS, 3), np.float32),
        right_joints=fixed_to_numpy(table.column("right_joints"), (NUM_JOINTS, 3), np.float32),
        left_visible=fixed_to_numpy(table.column("left_visible"), (NUM_JOINTS,), bool),
        right_visible=fixed_to_numpy(table.column("right_visible"), (NUM_JOINTS,), bool),
        # Only a column without nulls is a clock (rows of several recordings may mix clocked and not).
        source_ts_ns=ts.to_numpy().astype(np.int64) if ts.null_count == 0 and len(ts) else None,
        left_confidence=_confidence_from_arrow(table, "left_confidence"),
        right_confidence=_confidence_from_arrow(table, "right_confidence"),
    )


def _confidence_from_arrow(table: pa.Table, column: str) -> np.ndarray | None:
    """(T, 21) float32 when every row has a score (one recording's rows all do, or none do)."""
    if column not in table.column_names:
        return None
    col = table.column(column)
    if not len(col) or col.null_count:
        return None
    return fixed_to_numpy(col, (NUM_JOINTS,), np.float32)


# --- DuckDB catalog --------------------------------------------------------------------------


def _empty_file(data_dir: str | Path, table: str) -> Path:
    """An empty Parquet file with the table's columns, so a view exists before any data does."""
    path = warehouse_dir(data_dir) / "_empty" / f"{table}.parquet"
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        schema = TABLES[table]
        if table not in UNPARTITIONED:
            schema = (
                schema.append(pa.field("source", pa.string())) if "source" not in schema.names else schema
            )
        with atomic_path(path) as tmp:
            pq.write_table(schema.empty_table(), tmp)
    return path


def view_source_sql(data_dir: str | Path, table: str) -> str:
    """The FROM clause of a table's view: its Parquet files by absolute path, or an empty file."""
    base = table_dir(data_dir, table).resolve()
    glob = f"{base}/{_part_glob(table)}"
    remote = storage.warehouse_location(data_dir) is not None
    files = [str(f) for f in table_files(data_dir, table)] if remote else []
    if table in UNPARTITIONED:
        opts = ""
    elif table in SHARDED:
        # shard=<kkk> is a folder only; the views select their columns by name, so it never shows.
        opts = ", hive_partitioning = true, hive_types = {'source': VARCHAR, 'shard': VARCHAR}"
    else:
        opts = ", hive_partitioning = true, hive_types = {'source': VARCHAR}"
    if not (files if remote else any(base.glob(_part_glob(table)))):
        return f"read_parquet('{_empty_file(data_dir, table).resolve()}')"
    if "source" in TABLES[table].names:
        opts = ""  # the column is in the files; the folder name only mirrors it
    if remote:  # the pointers' files by URL: uploads no pointer names are never read
        listed = ", ".join("'" + f.replace("'", "''") + "'" for f in files)
        return f"read_parquet([{listed}]{opts})"
    return f"read_parquet('{glob}'{opts})"


def refresh_catalog(data_dir: str | Path) -> Path:
    """(Re)create <data-dir>/openego.duckdb with one view per table, by absolute paths.

    Built in a temporary file and renamed over the old one, under a lock of its own (never the
    catalog file): concurrent refreshes never fail on DuckDB's file lock, a process holding the old
    catalog open keeps reading it, and the last refresh saw every publish that finished before it."""
    path = catalog_path(data_dir)
    path.parent.mkdir(parents=True, exist_ok=True)
    recover(data_dir)
    template = views_sql()
    with _flock(path.with_name(f".{path.name}.lock")):
        sql = template.format(**{t: view_source_sql(data_dir, t) for t in TABLES})
        with atomic_path(path) as tmp:
            try:
                con = duckdb.connect(str(tmp))
                try:
                    if storage.warehouse_location(data_dir) is not None:
                        storage.duckdb_s3_setup(con)  # the views read s3:// files (httpfs)
                    con.execute(sql)
                    con.execute("CHECKPOINT")
                finally:
                    con.close()
            finally:
                tmp.with_name(tmp.name + ".wal").unlink(missing_ok=True)
    return path


def connect(data_dir: str | Path, read_only: bool = True) -> duckdb.DuckDBPyConnection:
    path = catalog_path(data_dir)
    if not path.exists():
        refresh_catalog(data_dir)
    con = duckdb.connect(str(path), read_only=read_only)
    # Footers read once per connection: hand_frames is thousands of part files (ingest parts), and a
    # query filtered on a recording otherwise reads every footer again. Files are never rewritten
    # in place (a publish writes new names), and DuckDB checks each file's mtime besides.
    con.execute("SET parquet_metadata_cache = true")
    if storage.warehouse_location(data_dir) is not None:
        storage.duckdb_s3_setup(con)
    return con
