"""From native files to warehouse tables: read, quarantine, publish (plain Python, no Dagster).

`ingest_source` lists a source's recordings once, files each under its shard (a stable hash of
its id, `openego_assets.shards`) and reads shard by shard. Each shard's `recordings`,
`hand_frames`, `primitives`, `quarantine` and `splits` go into temp folders and `warehouse.publish`
swaps them in together with the shard's manifest (the native files it read): a failed or
interrupted shard is left wholly as it was, a finished one wholly new, other shards untouched. A
shard whose manifest did not change since its last publish is skipped without reading a file.
Nothing is left in a staging folder for a later step to pick up.

Who is to blame decides what happens:
- bad data (`ReaderError`: this file, this reason) quarantines that recording, the rest goes on;
- a shared file many recordings depend on (`SharedFileError`), a missing hand or MANO model, a
  root that is gone or unreadable, a reader bug: `IngestError`, nothing of the source is published;
- more than `max_quarantine_fraction` of the source's recordings quarantined (checked before each
  shard is published): `IngestError` too, that shard not published;
- the code's shard count of the source differs from the warehouse's: `IngestError` (re-shard).
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import re
import shutil
import stat
import uuid
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import overload

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from openego_assets import quality, shards, storage, warehouse
from openego_assets.annotation.pipeline import annotate_and_score
from openego_assets.arrow_utils import row_ranges
from openego_assets.atomic import atomic_path
from openego_assets.errors import ReaderError, SharedFileError
from openego_assets.licenses import LICENSES
from openego_assets.recording import RecordingData
from openego_assets.sources import get_reader, remote
from openego_assets.sources.base import RecordingRef, SourceReader
from openego_assets.storage import is_remote
from openego_assets.tasks import tasks_table
from openego_assets.transforms.actors import primitive_over
from schemas.records import PlatformConfig, Primitive, QuarantineEntry, SourceRoot
from schemas.sources import SOURCE_IDS, Origin, Split
from schemas.tables import TABLES

log = logging.getLogger(__name__)
REMOTE_CACHE_UNUSED = Path(os.devnull)  # listing an S3 root writes nothing
FLUSH_ROWS = 250_000
# hand_frames parts: a shard's frames are cut into part files before recordings whose id hashes to
# 0 modulo this (content-defined: the cuts depend on the ids alone, so recordings that come, go or
# change elsewhere in the shard leave a part as it was). A re-ingest takes an unchanged part as it
# is (a hard link) and rewrites only the parts holding changed recordings: ~1/16 of a shard each.
PART_RECORDINGS = 16
# The tables one read pass of a shard writes; published together (with its manifest) or not at all.
SHARD_TABLES = (
    "recordings",
    "hand_frames",
    "primitives",
    "quarantine",
    "splits",
    "tasks",  # derived from the recordings (openego_assets/tasks.py)
    "primitive_scores",  # every primitive checked against the hands' motion (annotation/pipeline.py)
)
SOURCE_TABLES = (*SHARD_TABLES, "license_manifest")
# Bump when what a shard's rows depend on changes beyond its files and options (forces re-reads).
MANIFEST_FORMAT = 2  # 2: tasks and primitive_scores rows
# Bump when what one recording's rows depend on changes beyond its files, its reader and the
# roots' options (a recording whose digest is unchanged has its published rows copied, not read).
RECORDING_DIGEST_FORMAT = 1
HASHED_FILE_BYTES = 64 * 1024  # files this small (annotation JSON, calibration) are hashed too
MANO_FILES = ("MANO_RIGHT.pkl", "MANO_LEFT.pkl")


class IngestError(RuntimeError):
    """A source's ingest cannot go on and published nothing: what failed, why, and what to do."""

    def __init__(self, source: str, cause: str, hint: str, file: str | Path | None = None):
        self.source, self.cause, self.hint = source, cause, hint
        self.file = _printable(str(file)) if file is not None else None
        where = f"{self.file}: " if self.file else ""
        super().__init__(f"{source}: {where}{cause}. {hint}")


def _printable(text: str) -> str:
    """A path or text as valid UTF-8: bytes that are not (surrogate escapes) become \\udcXX."""
    return text.encode("utf-8", "backslashreplace").decode("utf-8")


def _is_model_missing(e: BaseException) -> bool:
    # Both are FileNotFoundError subclasses whose message says what to install or set.
    from openego_assets.detection.model import ModelMissingError
    from openego_assets.mano import ManoModelMissing

    return isinstance(e, (ModelMissingError, ManoModelMissing))


@dataclass
class StageResult:
    source: str
    recordings: int = 0
    frames: int = 0
    primitives: int = 0
    quarantined: list[QuarantineEntry] = field(default_factory=list)
    readers: dict[str, int] = field(default_factory=dict)
    published: dict[str, int] = field(default_factory=dict)
    # Per shard ingested: "read" (published anew) or "skipped" (manifest unchanged, nothing read).
    shards: dict[int, str] = field(default_factory=dict)
    digests: dict[int, str] = field(default_factory=dict)  # per shard: its manifest's digest
    # Of `recordings`: those of a re-read shard whose files did not change, their published rows
    # copied instead of read (`ingest_shard`); the rest went through the readers.
    reused: int = 0
    # hand_frames parts of the re-read shards: taken whole (hard-linked, unchanged) and written.
    parts_linked: int = 0
    parts_written: int = 0

    @property
    def skipped(self) -> list[int]:
        return sorted(k for k, v in self.shards.items() if v == "skipped")


IngestResult = StageResult


def _quarantine(source: str, ref: RecordingRef | None, file: str | Path, reason: str) -> QuarantineEntry:
    return QuarantineEntry(
        source=source,
        recording_id=_printable(ref.recording_id) if ref else None,
        file=_printable(remote.to_url(file) or str(file)),  # an S3 root's file by its URL
        reason=_printable(reason),
        quarantined_at=datetime.now(UTC),
    )


def check_roots(source: str, roots: list[SourceRoot], config_file: str | Path | None = None) -> None:
    """Fail (IngestError) on a root that is gone or unreadable, or a MANO folder asked for and absent."""
    where = f"it is listed in {config_file}" if config_file else "it is in the platform config"
    for root in roots:
        if is_remote(root.root):
            try:
                if not remote.RemoteRoot(root.root, REMOTE_CACHE_UNUSED).files():
                    raise ReaderError(root.root, "no object under this prefix")
            except ReaderError as e:
                raise IngestError(
                    source,
                    f"S3 root of source {source} (reader {root.reader}) cannot be listed ({e.reason}); {where}",
                    "check the URI and the AWS_* credentials/endpoint in the environment",
                    root.root,
                ) from e
            continue
        path = Path(root.root)
        if not path.exists():
            raise IngestError(
                source,
                f"root of source {source} (reader {root.reader}) does not exist; {where}",
                f"point it at the data with `openego ingest --source {root.reader} --root NEW_DIR` "
                f"(replaces the source's roots) or drop it with `openego roots remove {source} {path}`",
                path,
            )
        try:
            if path.is_dir():
                with os.scandir(path) as it:
                    next(it, None)
            else:
                path.open("rb").close()
        except OSError as e:
            raise IngestError(
                source,
                f"root of source {source} is unreadable ({e.strerror or e}); {where}",
                "give the user running the ingest read access to it, or point the source elsewhere",
                path,
            ) from e
        mano = root.options.get("mano_model_dir")
        if mano is not None and not all((Path(mano) / f).is_file() for f in MANO_FILES):
            raise IngestError(
                source,
                f"mano_model_dir {mano} of root {path} does not hold {' and '.join(MANO_FILES)}",
                "put the MANO v1.2 model files there (https://mano.is.tue.mpg.de; never shipped) or "
                "remove the option to estimate hands by detection",
                mano,
            )


Found = tuple[RecordingRef, SourceReader, str]  # a discovered recording, its reader and the reader's name


def discover(source: str, roots: list[SourceRoot], remote_cache: str | Path | None = None) -> list[Found]:
    """Every recording of `source` under its roots, sorted by recording id, nothing read yet.

    An s3:// root is listed into its skeleton under `remote_cache` (sources/remote.py) and
    discovered there. Anything but bad data while listing (a shared file, a reader bug) raises
    `IngestError`."""
    if source not in SOURCE_IDS:
        raise ValueError(f"unknown source {source!r}; expected one of {SOURCE_IDS}")
    check_roots(source, roots)
    refs: list[Found] = []
    for root in roots:
        if is_remote(root.root):
            if remote_cache is None:
                raise ValueError(f"{root.root}: an S3 root needs a cache folder for its skeleton")
            path = remote.RemoteRoot(root.root, remote_cache).skeleton()
        else:
            path = Path(root.root)
        reader = get_reader(root.reader, **root.options)
        try:
            refs += [(ref, reader, root.reader) for ref in reader.discover(path) if ref.source == source]
        except SharedFileError as e:
            raise _shared_file_failure(source, e) from e
        except Exception as e:
            raise _unexpected(source, root.reader, path, e, "listing the recordings under") from e
    refs.sort(key=lambda r: r[0].recording_id)  # hand_frames is sorted by recording_id
    return refs


def by_shard(source: str, refs: list[Found]) -> dict[int, list[Found]]:
    """The discovered recordings of each shard (from the id alone: nothing is read)."""
    count = shards.shard_count(source)
    out: dict[int, list[Found]] = {k: [] for k in range(count)}
    for found in refs:
        out[shards.shard_of(found[0].recording_id, count)].append(found)
    return out


def iter_source(
    source: str, roots: list[SourceRoot], on_quarantine: Callable[[QuarantineEntry], None]
) -> Iterator[tuple[str, RecordingData]]:
    """Yield (reader name, recording) for every good recording of `source` under its roots."""
    yield from iter_refs(source, discover(source, roots), on_quarantine)


@overload
def iter_refs(
    source: str, refs: list[Found], on_quarantine: Callable[[QuarantineEntry], None]
) -> Iterator[tuple[str, RecordingData]]: ...


@overload
def iter_refs(
    source: str,
    refs: list[Found],
    on_quarantine: Callable[[QuarantineEntry], None],
    *,
    reuse: set[str],
) -> Iterator[tuple[str, RecordingData | str]]: ...


def iter_refs(
    source: str,
    refs: list[Found],
    on_quarantine: Callable[[QuarantineEntry], None],
    *,
    reuse: set[str] | None = None,
) -> Iterator[tuple[str, RecordingData | str]]:
    """Read `refs` (sorted by id), yielding (reader name, recording) for every good one.

    A recording whose read fails with `ReaderError` goes to `on_quarantine` with the file and the
    reason. Anything else is not the recording's fault and raises `IngestError`. A recording id in
    `reuse` is not read: (reader name, its id) is yielded in its place.
    """
    seen: set[str] = set()
    for ref, reader, name in refs:
        bad_name = _not_utf8(ref)
        if bad_name:
            on_quarantine(_quarantine(source, ref, ref.path, bad_name))
            continue
        if ref.recording_id in seen:
            on_quarantine(_quarantine(source, ref, ref.path, f"duplicate recording id {ref.recording_id}"))
            continue
        if reuse and ref.recording_id in reuse:
            seen.add(ref.recording_id)
            yield name, ref.recording_id
            continue
        try:
            with remote.fetched_for([ref.path, *ref.files.values()]):  # an S3 root's large files
                data = reader.read(ref)  # type: ignore[attr-defined]
            data.validate(str(ref.path))
            if remote.root_of(ref.path) is not None:  # rows name the objects, not the cache
                uris = {k: remote.to_url(getattr(data.recording, k)) for k in ("raw_uri", "video_uri")}
                data.recording = data.recording.model_copy(update=uris)
        except ReaderError as e:
            on_quarantine(_quarantine(source, ref, e.file, e.reason))
            continue
        except SharedFileError as e:
            raise _shared_file_failure(source, e) from e
        except Exception as e:
            raise _unexpected(source, name, ref.path, e, "reading") from e
        if data.recording.source != source or data.recording_id != ref.recording_id:
            on_quarantine(
                _quarantine(
                    source, ref, ref.path, f"reader returned {data.recording_id} for {ref.recording_id}"
                )
            )
            continue
        seen.add(ref.recording_id)
        yield name, data


# --- shard manifests: what a shard's rows were read from ------------------------------------


def _file_entry(path: Path, st: os.stat_result) -> dict:
    entry: dict = {"path": _printable(str(path)), "size": st.st_size, "mtime_ns": st.st_mtime_ns}
    if st.st_size <= HASHED_FILE_BYTES:
        try:
            entry["blake2b"] = hashlib.blake2b(path.read_bytes(), digest_size=16).hexdigest()
        except OSError:
            pass  # unreadable: the reader will say so when the shard is read
    return entry


def _list_files(path: Path, recursive: bool, out: dict[str, dict], keys: list[str]) -> None:
    """Add the entries under `path` to `out` (each file once) and their keys to `keys`."""
    try:
        st = path.stat()
    except OSError:
        key = _printable(str(path))
        out.setdefault(key, {"path": key, "missing": True})
        keys.append(key)
        return
    if not stat.S_ISDIR(st.st_mode):  # (the stat above follows links as is_dir() would)
        key = _printable(str(path))
        if key not in out:
            out[key] = _file_entry(path, st)
        keys.append(key)
        return
    if recursive:
        for dirpath, dirnames, filenames in os.walk(path):
            dirnames.sort()
            for fn in sorted(filenames):
                f = Path(dirpath) / fn
                key = _printable(str(f))
                if key not in out:
                    try:
                        out[key] = _file_entry(f, f.stat())
                    except OSError:
                        continue
                keys.append(key)
        return
    # A folder above the recording (its root, a split folder): its own files only, not its tree.
    with os.scandir(path) as it:
        for e in sorted(it, key=lambda e: e.name):
            if e.is_file():
                f = Path(e.path)
                key = _printable(str(f))  # the key a manifest written before per-recording digests has
                if key not in out:
                    out[key] = _file_entry(f, e.stat())
                keys.append(key)


def _is_below(path: Path, folder: Path) -> bool:
    """`folder in path.parents`, by their normalized strings: `parents` builds a Path per level."""
    above = str(folder)
    return str(path).startswith(above if above.endswith("/") else above + "/")


def shard_manifest(source: str, shard: int, refs: list[Found], roots: list[SourceRoot]) -> dict:
    """The native files a shard's recordings are read from (path, size, mtime_ns, blake2b of
    small ones) and the roots with their reader options; `digest` hashes all of it. (The split
    settings are not in it: a new seed recomputes the splits, it does not re-read the shard.)

    A recording's own folder is listed recursively; a folder a reader names above the recording
    (its root, a split folder) only by its own files (a shared annotation file, not the tree).

    `recording_digests` (not part of `digest`) has one digest per recording id: its own file
    entries (a shared file is in the digest of every recording that names it), its reader, the
    roots with their options and the formats. An unchanged one lets a re-read of the shard copy
    that recording's published rows instead of reading it (`ingest_shard`)."""
    files: dict[str, dict] = {}
    per_recording: dict[str, str] = {}
    roots_json = [r.model_dump(mode="json") for r in roots]
    common = json.dumps(
        {"format": MANIFEST_FORMAT, "recording_format": RECORDING_DIGEST_FORMAT, "source": source,
         "roots": roots_json},
        sort_keys=True,
    )  # fmt: skip
    for ref, _, name in refs:
        keys: list[str] = []
        own = Path(ref.path)
        _list_files(own, True, files, keys)
        for p in ref.files.values():
            p = Path(p)
            _list_files(p, not _is_below(own, p), files, keys)
        rid = _printable(ref.recording_id)
        entries = [files[k] for k in sorted(set(keys))]
        body_r = json.dumps([rid, name, entries], sort_keys=True)
        if rid not in per_recording:  # a duplicate id is quarantined, never reused
            per_recording[rid] = hashlib.blake2b(f"{common}|{body_r}".encode(), digest_size=16).hexdigest()
    body = {
        "format": MANIFEST_FORMAT,
        "source": source,
        "shard": shard,
        "shard_count": shards.shard_count(source),
        "roots": roots_json,
        "recordings": [_printable(ref.recording_id) for ref, _, _ in refs],
        "files": [files[k] for k in sorted(files)],
    }
    digest = hashlib.blake2b(json.dumps(body, sort_keys=True).encode(), digest_size=16).hexdigest()
    return {"digest": digest, **body, "recording_digests": per_recording}


def _not_utf8(ref: RecordingRef) -> str | None:
    for text in (ref.recording_id, str(ref.path)):
        try:
            text.encode("utf-8")
        except UnicodeEncodeError:
            return f"name is not valid UTF-8: {_printable(str(ref.path))!r}; rename it to ingest it"
    return None


def _shared_file_failure(source: str, e: SharedFileError) -> IngestError:
    return IngestError(
        source,
        f"a file the source's recordings depend on is unreadable: {e.reason}",
        "restore that file (download it again); nothing of the source was published",
        e.file,
    )


def _unexpected(source: str, reader: str, path: Path, e: Exception, doing: str) -> IngestError:
    if _is_model_missing(e):
        return IngestError(source, "a model the reader needs is missing", str(e), None)
    if isinstance(e, OSError) and not isinstance(e, (FileNotFoundError, IsADirectoryError)):
        return IngestError(
            source,
            f"cannot read the data ({type(e).__name__}: {e})",
            "check the disk, the mount and the permissions; nothing of the source was published",
            getattr(e, "filename", None) or path,
        )
    return IngestError(
        source,
        f"reader {reader} failed {doing} it with {type(e).__name__}: {e}",
        "this is a bug in the reader, not bad data (bad data raises ReaderError and is quarantined): "
        "report it with the traceback; nothing of the source was published",
        path,
    )


def derived_primitives(data: RecordingData) -> list[Primitive]:
    """A recording with no language of its own gets one primitive: its task over its whole span."""
    # A bare task id (HO-Cap's task_<n>: the id-to-name map is not published) is no language.
    if data.primitives or not data.recording.task or re.fullmatch(r"task_\d+", data.recording.task):
        return []
    f = data.frames
    t1 = float(f.t_s[-1]) if len(f) else 0.0
    return [
        primitive_over(
            f,
            f"{data.recording_id}#task",
            data.recording_id,
            0.0,
            t1,
            data.recording.task,
            objects=[o for o in data.extras.get("objects", []) if isinstance(o, str)],
            origin=Origin.DERIVED,
        )
    ]


def _records_table(rows: list[dict], table: str) -> pa.Table:
    return pa.Table.from_pylist(rows, schema=TABLES[table])


def _recording_tables(data: RecordingData) -> tuple[dict, list[dict], pa.Table, list[dict]]:
    rec = data.recording.model_dump()
    base = data.primitives + derived_primitives(data)
    extra, scores = annotate_and_score(data, base)
    prims = [p.model_dump() for p in base + extra]
    frames = warehouse.hand_frames_to_arrow(data.recording_id, data.frames)
    # Text a reader passed through that is not UTF-8 (surrogate escapes) cannot be stored.
    _records_table([rec], "recordings")
    _records_table(prims, "primitives")
    return rec, prims, frames, [s.model_dump() for s in scores]


def ingest_source(
    data_dir: str | Path,
    source: str,
    roots: list[SourceRoot],
    progress: Callable[[str], None] | None = None,
    *,
    config: PlatformConfig | None = None,
    max_quarantine_fraction: float | None = None,
    config_file: str | Path | None = None,
    shards_wanted: Iterable[int] | None = None,
    force: bool = False,
) -> StageResult:
    """Ingest the shards `shards_wanted` of `source` (all of them by default), each published on
    its own with its manifest; a shard whose manifest is unchanged is skipped (nothing read)
    unless `force`.

    Raises IngestError for anything that is not one recording's bad data (the failing shard is not
    published; shards published before it stay), when more than `max_quarantine_fraction` of the
    source's recordings were quarantined, and when the source's shard count changed."""
    config = config or PlatformConfig()
    result = StageResult(source)
    count = shards.shard_count(source)
    wanted = sorted(set(shards_wanted)) if shards_wanted is not None else list(range(count))
    bad = [k for k in wanted if not 0 <= k < count]
    if bad:
        raise ValueError(f"{source} has shards 0..{count - 1}; no shard {bad[0]}")
    check_roots(source, roots, config_file)
    try:
        warehouse.check_shard_count(data_dir, source, count)
    except warehouse.ShardCountChanged as e:
        raise IngestError(source, "its shard count changed", str(e)) from None
    found = by_shard(source, discover(source, roots, Path(data_dir) / "cache" / "remote"))
    # The quarantine limit is over the whole source: every recording found, every shard's bad ones
    # (the published count of the shards this run does not read), so small shards are not judged alone.
    total = sum(len(v) for v in found.values())
    bad = sum(
        (warehouse.read_manifest(data_dir, source, k) or {}).get("quarantined", 0)
        for k in range(count)
        if k not in wanted
    )
    for k in wanted:
        bad += ingest_shard(
            data_dir,
            source,
            k,
            found[k],
            roots,
            result,
            progress,
            config,
            max_quarantine_fraction,
            force,
            quarantine_base=(bad, total),
        )
    if wanted:
        write_license_manifest(data_dir, source)
        result.published["license_manifest"] = 1
    return result


def ingest_shard(
    data_dir: str | Path,
    source: str,
    shard: int,
    refs: list[Found],
    roots: list[SourceRoot],
    result: StageResult,
    progress: Callable[[str], None] | None,
    config: PlatformConfig,
    max_quarantine_fraction: float | None,
    force: bool = False,
    quarantine_base: tuple[int, int] | None = None,
) -> int:
    """Read one shard's recordings and publish its tables and manifest together (or skip it).

    `quarantine_base`: (recordings quarantined in the source's other shards, recordings the source
    has); the limit is checked on the source's total. Returns the shard's quarantined count."""
    with warehouse.source_lock(data_dir, source, shard):
        warehouse.recover(data_dir, f"{source}-{shard:03d}")
        manifest = shard_manifest(source, shard, refs, roots)
        result.digests[shard] = manifest["digest"]
        old = warehouse.read_manifest(data_dir, source, shard)
        if not force and old is not None and old.get("digest") == manifest["digest"]:
            result.shards[shard] = "skipped"
            return int(old.get("quarantined", 0))
        reuse = set() if force or old is None else _reusable(manifest, old)
        shard_result = StageResult(source)
        writers = {
            t: warehouse.PartitionWriter(
                data_dir,
                t,
                source,
                shard=shard,
                row_group_size=warehouse.HAND_FRAMES_ROW_GROUP if t == "hand_frames" else None,
            )
            for t in SHARD_TABLES
        }
        manifest_tmp = warehouse.manifest_path(data_dir, source, shard).parent.with_name(
            f".tmp-shard={shard:03d}-{uuid.uuid4().hex[:8]}"
        )
        try:
            manifest["hand_frames_parts"] = []
            if refs:  # a shard without recordings only removes what it held: no empty files
                published_rows = _PublishedRows(data_dir, source, shard, reuse, old or {}) if reuse else None
                manifest["hand_frames_parts"] = _read_into(
                    writers, source, refs, shard_result, progress, config, published_rows
                )
            n_bad = len(shard_result.quarantined)
            bad_before, total = quarantine_base or (0, shard_result.recordings + n_bad)
            if (
                max_quarantine_fraction is not None
                and total
                and bad_before + n_bad > (max_quarantine_fraction * total)
            ):
                reasons = "; ".join(f"{q.file}: {q.reason}" for q in shard_result.quarantined[:3])
                raise IngestError(
                    source,
                    f"{bad_before + n_bad} of {total} recordings quarantined, more than the allowed "
                    f"{max_quarantine_fraction:.0%} (shard {shard}: {n_bad}; first: {reasons})",
                    "fix the files or the reader options (is this the right --source for the folder?), "
                    "or raise max_quarantine_fraction; nothing of this shard was published",
                )
            manifest["recordings_read"] = shard_result.recordings - shard_result.reused
            manifest["recordings_reused"] = shard_result.reused
            manifest["quarantined"] = n_bad
            manifest_tmp.mkdir(parents=True)
            (manifest_tmp / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
            (manifest_tmp / SPLITS_MARKER).write_text(json.dumps(_splits_marker(manifest["digest"], config)))
            published = warehouse.publish(
                data_dir,
                source,
                list(writers.values()),
                shard=shard,
                extra=[(manifest_tmp, warehouse.manifest_path(data_dir, source, shard).parent)],
            )
        except BaseException:
            for w in writers.values():
                w.abort()
            if not any(w.journaled for w in writers.values()):
                shutil.rmtree(manifest_tmp, ignore_errors=True)
            raise
    result.shards[shard] = "read"
    result.recordings += shard_result.recordings
    result.reused += shard_result.reused
    result.parts_linked += shard_result.parts_linked
    result.parts_written += shard_result.parts_written
    result.frames += shard_result.frames
    result.primitives += shard_result.primitives
    result.quarantined += shard_result.quarantined
    for name, n in shard_result.readers.items():
        result.readers[name] = result.readers.get(name, 0) + n
    for t, n in published.items():
        result.published[t] = result.published.get(t, 0) + n
    return len(shard_result.quarantined)


def _reusable(manifest: dict, old: dict) -> set[str]:
    """The recordings whose digest equals the one at the shard's last publish (files, reader,
    roots and formats unchanged). Only those the last publish stored are copied (`_PublishedRows`):
    a recording quarantined then is simply read again."""
    before = old.get("recording_digests") or {}  # a manifest written before recording digests: none
    return {rid for rid, d in manifest["recording_digests"].items() if before.get(rid) == d}


def starts_part(recording_id: str) -> bool:
    """Whether a recording begins a new hand_frames part (`PART_RECORDINGS`)."""
    return shards.id_hash(recording_id, person=b"openego-part") % PART_RECORDINGS == 0


class _PublishedRows:
    """One shard's currently published rows of the tables a recording's read produces, to copy
    those of unchanged recordings. recordings, primitives and primitive_scores are read back whole
    (through the warehouse's read path: local or s3://); hand_frames part by part as the copy
    needs them, where the shard's manifest lists its parts (else whole too)."""

    TABLES = ("recordings", "primitives", "primitive_scores")

    def __init__(self, data_dir: str | Path, source: str, shard: int, wanted: set[str], old: dict):
        self.data_dir, self.source, self.shard = data_dir, source, shard
        self.tables: dict[str, pa.Table] = {}
        self.ranges: dict[str, dict[str, tuple[int, int]]] = {}
        for t in self.TABLES:
            self._load(t)
        local = storage.warehouse_location(data_dir) is None  # s3://: no lazy reads, no hard links
        self.parts: list[dict] = (old.get("hand_frames_parts") or []) if local else []
        self.folder = warehouse.shard_dir(data_dir, "hand_frames", source, shard)
        if self.parts and not self._parts_as_listed():
            self.parts = []
        if self.parts:
            frame_ids = {r for p in self.parts for r in p["recordings"]}
        else:  # a warehouse written before manifests listed parts, or on S3: one read of the shard
            self._load("hand_frames")
            frame_ids = set(self.ranges["hand_frames"])
        self.part_of = {r: i for i, p in enumerate(self.parts) for r in p["recordings"]}
        self._decoded: tuple[int, pa.Table, dict[str, tuple[int, int]]] | None = None
        stored = self.ranges["recordings"]
        # Copy only recordings the last publish stored whole: a row in every table it must have.
        self.ids = {r for r in wanted if r in stored and r in frame_ids}

    def _parts_as_listed(self) -> bool:
        """Whether the shard's files are the manifest's parts (names and row counts, from the
        footers): a listing that does not match is not trusted, the shard is read back whole."""
        files = {p.name for p in self.folder.glob("*.parquet")} if self.folder.is_dir() else set()
        listed = {p["file"] for p in self.parts if p["file"] is not None}
        if files != listed:
            return False
        schema = TABLES["hand_frames"]
        try:
            for p in self.parts:
                if p["file"] is not None:
                    meta = pq.read_metadata(self.folder / p["file"])
                    if meta.num_rows != p["rows"] or not meta.schema.to_arrow_schema().equals(
                        schema, check_metadata=False
                    ):
                        return False
        except (OSError, pa.ArrowException):
            return False
        return True

    def _load(self, table: str) -> None:
        try:
            t = warehouse.read_table(self.data_dir, table, [self.source], shard=self.shard)
        except (OSError, pa.ArrowException) as e:
            raise self._unreadable(table, e) from e
        self.tables[table] = t
        self.ranges[table] = row_ranges(t.column("recording_id"))  # a non-contiguous one is read

    def _unreadable(self, table: str, e: BaseException) -> IngestError:
        return IngestError(
            self.source,
            f"the published {table} rows of shard {self.shard} cannot be read back ({type(e).__name__}: {e})",
            f"re-read the shard whole with `openego ingest --source {self.source} --shard {self.shard} --force`",
            warehouse.shard_dir(self.data_dir, table, self.source, self.shard),
        )

    def rows(self, table: str, recording_id: str) -> pa.Table:
        if table == "hand_frames" and self.parts:
            i = self.part_of[recording_id]
            if self._decoded is None or self._decoded[0] != i:  # the copy walks the parts in order
                file = self.parts[i]["file"]
                if file is None:  # a part of recordings without frames
                    t = TABLES["hand_frames"].empty_table()
                else:
                    try:
                        t = warehouse.read_parquet(self.folder / file, schema=TABLES["hand_frames"])
                    except (OSError, pa.ArrowException) as e:
                        raise self._unreadable("hand_frames", e) from e
                self._decoded = (i, t, row_ranges(t.column("recording_id")))
            _, t, ranges = self._decoded
            start, stop = ranges.get(recording_id, (0, 0))
            return t.slice(start, stop - start)
        start, stop = self.ranges[table].get(recording_id, (0, 0))
        return self.tables[table].slice(start, stop - start)

    def linkable_part(self, recording_id: str, order: list[str], position: dict[str, int]) -> dict | None:
        """The published part that begins with `recording_id`, if it can be taken as it is: its
        recordings all unchanged, next to each other in the shard's order now, the one after them
        (if any) beginning a part, and its file present."""
        i = self.part_of.get(recording_id)
        if i is None or self.parts[i]["recordings"][0] != recording_id:
            return None
        part = self.parts[i]
        ids = part["recordings"]
        at = position[recording_id]
        if order[at : at + len(ids)] != ids or not all(r in self.ids for r in ids):
            return None
        if at + len(ids) < len(order) and not starts_part(order[at + len(ids)]):
            return None
        if part["file"] is not None and not (self.folder / part["file"]).is_file():
            return None
        return part


class _FrameParts:
    """A shard's hand_frames written as part files cut before each recording that `starts_part`,
    in pieces of FLUSH_ROWS rows (bounded memory), each part listed for the manifest with its
    recordings, rows and check statistics (`quality.frame_stats`). A published part whose
    recordings are all unchanged is taken as it is (`link`)."""

    def __init__(self, writer: warehouse.PartitionWriter, source: str):
        self.writer, self.source = writer, source
        self.parts: list[dict] = []
        self.ids: list[str] = []  # the open part's recordings
        self._file: warehouse.PartFile | None = None
        self._batch: list[pa.Table] = []
        self._batch_rows = 0
        self._stats: list[dict] = []
        self.linked = 0  # parts taken whole

    def add(self, recording_id: str, rows: pa.Table) -> None:
        if self.ids and starts_part(recording_id):
            self.close_part()
        self.ids.append(recording_id)
        if rows.num_rows:
            self._batch.append(rows)
            self._batch_rows += rows.num_rows
        if self._batch_rows >= FLUSH_ROWS:
            self._flush()

    def _flush(self) -> None:
        if not self._batch:
            return
        t = pa.concat_tables(self._batch)
        if self._file is None:
            self._file = self.writer.open_part()
        self._file.write(t)
        self._stats.append(quality.frame_stats(t, self.source))
        self._batch, self._batch_rows = [], 0

    def close_part(self) -> None:
        if not self.ids:
            return
        self._flush()
        file = self._file.close() if self._file is not None else None
        stats = quality.combine_frame_stats(self._stats)
        self.parts.append({"file": file, "recordings": self.ids, "rows": stats["rows"], "stats": stats})
        self.ids, self._file, self._stats = [], None, []

    def link(self, folder: Path, part: dict) -> None:
        """Take a published part as the next one: its file hard-linked, its listing kept (its
        statistics computed again if they are of another format)."""
        self.close_part()
        if part["file"] is not None and part.get("stats", {}).get("format") != quality.FRAME_STATS_FORMAT:
            rows = warehouse.read_parquet(folder / part["file"], schema=TABLES["hand_frames"])
            part = {**part, "stats": quality.frame_stats(rows, self.source)}
        file = (  # its footer was read by _PublishedRows
            self.writer.add_file(folder / part["file"], checked_rows=part["rows"])
            if part["file"] is not None
            else None
        )
        self.parts.append({**part, "file": file})
        self.linked += 1

    def finish(self) -> list[dict]:
        self.close_part()
        return self.parts


class _TableRows:
    """A table's rows in recording order, from new row dicts and copied Arrow slices alike."""

    def __init__(self, table: str):
        self.name = table
        self.parts: list[pa.Table] = []
        self.pending: list[dict] = []

    def add_rows(self, rows: list[dict]) -> None:
        self.pending += rows

    def add_table(self, t: pa.Table) -> None:
        self._flush()
        self.parts.append(t)

    def _flush(self) -> None:
        if self.pending:
            self.parts.append(_records_table(self.pending, self.name))
            self.pending = []

    def table(self) -> pa.Table:
        self._flush()
        schema = TABLES[self.name]
        # Copied slices are of the schema already: a cast each (hundreds a shard) costs more than the copy.
        parts = [p if p.schema.equals(schema) else p.select(schema.names).cast(schema) for p in self.parts]
        return pa.concat_tables(parts) if parts else schema.empty_table()


def _read_into(
    writers: dict[str, warehouse.PartitionWriter],
    source: str,
    refs: list[Found],
    result: StageResult,
    progress: Callable[[str], None] | None,
    config: PlatformConfig,
    published: _PublishedRows | None = None,
) -> list[dict]:
    """The read pass of one shard: every table's rows into its writer's temp folder (frames in
    parts, `_FrameParts`). A recording in `published.ids` is not read: its published rows are
    copied, in the place a read would have put them, so the shard's tables equal those of a full
    read; a published part of such recordings only is taken whole. Returns the parts' listing."""
    frames = _FrameParts(writers["hand_frames"], source)
    recs_rows, prim_rows, score_rows = (
        _TableRows("recordings"), _TableRows("primitives"), _TableRows("primitive_scores"),
    )  # fmt: skip
    reuse = published.ids if published is not None else set()
    order = [ref.recording_id for ref, _, _ in refs]
    position: dict[str, int] = {}
    for i, rid in enumerate(order):
        position.setdefault(rid, i)
    linked: list[str] = []  # the rest of a part taken whole: their frames are in it
    for name, data in iter_refs(source, refs, result.quarantined.append, reuse=reuse):
        if isinstance(data, str):  # an unchanged recording: its rows as published
            assert published is not None
            recs_rows.add_table(published.rows("recordings", data))
            prims_t = published.rows("primitives", data)
            prim_rows.add_table(prims_t)
            score_rows.add_table(published.rows("primitive_scores", data))
            result.reused += 1
            n_prims = prims_t.num_rows
            if linked:
                if linked.pop(0) != data:
                    raise AssertionError(f"{data}: not the next recording of the part taken whole")
                n_frames = 0
            else:
                part = published.linkable_part(data, order, position)
                if part is not None and (not frames.ids or starts_part(data)):
                    frames.link(published.folder, part)
                    linked = list(part["recordings"][1:])
                    n_frames = part["rows"]
                else:
                    t = published.rows("hand_frames", data)
                    frames.add(data, t)
                    n_frames = t.num_rows
        else:
            try:
                rec, prims, t, scores = _recording_tables(data)
            except (UnicodeEncodeError, pa.ArrowInvalid) as e:
                result.quarantined.append(
                    _quarantine(source, None, data.recording_id, f"cannot be stored: {type(e).__name__}: {e}")
                )
                continue
            recs_rows.add_rows([rec])
            prim_rows.add_rows(prims)
            score_rows.add_rows(scores)
            result.readers[name] = result.readers.get(name, 0) + 1
            n_prims = len(prims)
            if progress:
                progress(data.recording_id)
            frames.add(data.recording_id, t)
            n_frames = t.num_rows
        result.recordings += 1
        result.frames += n_frames
        result.primitives += n_prims
    if linked:
        raise AssertionError(f"the part taken whole lacks {linked[:3]}")
    parts = frames.finish()
    result.parts_linked += frames.linked
    result.parts_written += len(parts) - frames.linked
    recs = recs_rows.table()
    writers["recordings"].write(recs)
    prims_t = prim_rows.table()
    writers["primitives"].write(prims_t.sort_by([("recording_id", "ascending"), ("t_start", "ascending")]))
    writers["primitive_scores"].write(score_rows.table())
    writers["quarantine"].write(_records_table([q.model_dump() for q in result.quarantined], "quarantine"))
    writers["splits"].write(compute_splits(recs, config))
    writers["tasks"].write(tasks_table(recs))
    return parts


def write_license_manifest(data_dir: str | Path, source: str, *, only_changed: bool = False) -> int:
    """The source's license row; rewritten only when it differs (every shard's step may call this).
    Returns its row count, or with `only_changed` the rows written (0: it was up to date)."""
    table = _records_table([LICENSES[source].model_dump()], "license_manifest")
    with warehouse.license_lock(data_dir, source):
        if warehouse.read_table(data_dir, "license_manifest", [source]).equals(table):
            return 0 if only_changed else table.num_rows
        return warehouse.write_partition(data_dir, "license_manifest", source, table)


def split_of(key: str, seed: int, heldout_fraction: float) -> str:
    """Deterministic split by a stable hash of (seed, key): the same key always lands in the same split."""
    h = int.from_bytes(hashlib.sha256(f"{seed}:{key}".encode()).digest()[:8], "big")
    return Split.HELDOUT.value if (h / 2**64) < heldout_fraction else Split.TRAIN.value


def compute_splits(recordings: pa.Table, config: PlatformConfig) -> pa.Table:
    """One split per recording; held out by recording, subject or environment (config.split_by)."""
    ids = recordings.column("recording_id").to_pylist()
    if config.split_by == "recording":
        keys = ids
    else:
        col = recordings.column(config.split_by).to_pylist()
        src = recordings.column("source").to_pylist()
        # A recording without the grouping key falls back to its own id.
        keys = [f"{s}:{k}" if k is not None else rid for s, k, rid in zip(src, col, ids, strict=True)]
    splits = [split_of(k, config.split_seed, config.heldout_fraction) for k in keys]
    return pa.table({"recording_id": ids, "split": splits}, schema=TABLES["splits"])


SPLITS_MARKER = "splits.json"  # beside a shard's manifest: the manifest and split settings its splits are of


def _splits_marker(digest: str, config: PlatformConfig) -> dict:
    return {
        "manifest": digest,
        "config": config.model_dump(mode="json", include={"heldout_fraction", "split_seed", "split_by"}),
    }


def splits_up_to_date(data_dir: str | Path, source: str, shard: int, config: PlatformConfig) -> bool:
    """Whether the shard's splits were computed from its current rows with these split settings
    (reads two small JSON files, no table)."""
    manifest = warehouse.read_manifest(data_dir, source, shard)
    marker = warehouse.manifest_path(data_dir, source, shard).with_name(SPLITS_MARKER)
    if manifest is None or not marker.exists():
        return False
    return json.loads(marker.read_text()) == _splits_marker(manifest["digest"], config)


def write_splits(data_dir: str | Path, source: str, config: PlatformConfig, shard: int) -> pa.Table | None:
    """Recompute one shard's splits from its recordings (reads that shard only); None when they
    are up to date already (nothing read)."""
    with warehouse.source_lock(data_dir, source, shard):
        if splits_up_to_date(data_dir, source, shard, config):
            return None
        recs = warehouse.read_table(data_dir, "recordings", [source], shard=shard)
        t = compute_splits(recs, config)
        writer = warehouse.PartitionWriter(data_dir, "splits", source, shard=shard)
        try:
            writer.write(t)
            warehouse.publish(data_dir, f"{source}-splits", [writer], shard=shard)
        except BaseException:
            writer.abort()
            raise
        manifest = warehouse.read_manifest(data_dir, source, shard)
        if manifest is not None:
            marker = warehouse.manifest_path(data_dir, source, shard).with_name(SPLITS_MARKER)
            with atomic_path(marker) as tmp:
                tmp.write_text(json.dumps(_splits_marker(manifest["digest"], config)))
    return t


def split_counts(t: pa.Table) -> dict[str, int]:
    vc = pc.value_counts(t.column("split")).to_pylist() if t.num_rows else []
    return {d["values"]: d["counts"] for d in vc}
