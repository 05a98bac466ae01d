"""From native files to warehouse tables: read, quarantine, publish (plain Python, no Dagster).

`ingest_source` is one read pass over a source's roots. It writes the source's `recordings`,
`hand_frames`, `primitives`, `quarantine`, `splits` and `license_manifest` partitions into temp
folders, then `warehouse.publish` swaps them in together: a failed or interrupted run leaves the
source wholly as it was, a finished one wholly new. Nothing is left in a staging folder for a later
step to pick up.

Who is to blame decides what happens:
- bad data (`ReaderError`: this file, this reason) quarantines that recording, the rest goes on;
- a shared file many recordings depend on (`SharedFileError`), a missing hand or MANO model, a
  root that is gone or unreadable, a reader bug: `IngestError`, nothing of the source is published;
- more than `max_quarantine_fraction` of the recordings quarantined: `IngestError` too.
"""

from __future__ import annotations

import hashlib
import logging
import os
import re
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc

from openego_assets import warehouse
from openego_assets.annotation.pipeline import annotate_and_score
from openego_assets.errors import ReaderError, SharedFileError
from openego_assets.licenses import LICENSES
from openego_assets.recording import RecordingData
from openego_assets.sources import get_reader
from openego_assets.sources.base import RecordingRef, SourceReader
from openego_assets.tasks import tasks_table
from openego_assets.transforms.actors import primitive_over
from schemas.records import PlatformConfig, Primitive, QuarantineEntry, SourceRoot
from schemas.sources import SOURCE_IDS, Origin, Split
from schemas.tables import TABLES

log = logging.getLogger(__name__)
FLUSH_ROWS = 250_000
# The tables one read pass of a source writes; published together or not at all.
SOURCE_TABLES = (
    "recordings",
    "hand_frames",
    "primitives",
    "quarantine",
    "splits",
    "license_manifest",
    "tasks",  # derived from the recordings (openego_assets/tasks.py)
    "primitive_scores",  # every primitive checked against the hands' motion (annotation/pipeline.py)
)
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


IngestResult = StageResult


def _quarantine(source: str, ref: RecordingRef | None, file: str | Path, reason: str) -> QuarantineEntry:
    return QuarantineEntry(
        source=source,
        recording_id=_printable(ref.recording_id) if ref else None,
        file=_printable(str(file)),
        reason=_printable(reason),
        quarantined_at=datetime.now(UTC),
    )


def check_roots(source: str, roots: list[SourceRoot], config_file: str | Path | None = None) -> None:
    """Fail (IngestError) on a root that is gone or unreadable, or a MANO folder asked for and absent."""
    where = f"it is listed in {config_file}" if config_file else "it is in the platform config"
    for root in roots:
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


def iter_source(
    source: str, roots: list[SourceRoot], on_quarantine: Callable[[QuarantineEntry], None]
) -> Iterator[tuple[str, RecordingData]]:
    """Yield (reader name, recording) for every good recording of `source` under its roots.

    A recording whose read fails with `ReaderError` goes to `on_quarantine` with the file and the
    reason. Anything else is not the recording's fault and raises `IngestError`.
    """
    if source not in SOURCE_IDS:
        raise ValueError(f"unknown source {source!r}; expected one of {SOURCE_IDS}")
    check_roots(source, roots)
    refs: list[tuple[RecordingRef, SourceReader, str]] = []
    for root in roots:
        path = Path(root.root)
        reader = get_reader(root.reader, **root.options)
        try:
            refs += [(ref, reader, root.reader) for ref in reader.discover(path) if ref.source == source]
        except SharedFileError as e:
            raise _shared_file_failure(source, e) from e
        except Exception as e:
            raise _unexpected(source, root.reader, path, e, "listing the recordings under") from e
    refs.sort(key=lambda r: r[0].recording_id)  # hand_frames is sorted by recording_id
    seen: set[str] = set()
    for ref, reader, name in refs:
        bad_name = _not_utf8(ref)
        if bad_name:
            on_quarantine(_quarantine(source, ref, ref.path, bad_name))
            continue
        if ref.recording_id in seen:
            on_quarantine(_quarantine(source, ref, ref.path, f"duplicate recording id {ref.recording_id}"))
            continue
        try:
            data = reader.read(ref)  # type: ignore[attr-defined]
            data.validate(str(ref.path))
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
) -> StageResult:
    """Read every recording of `source` under `roots` and publish its tables together.

    Raises IngestError (and publishes nothing) for anything that is not one recording's bad data,
    and when more than `max_quarantine_fraction` of the recordings were quarantined."""
    config = config or PlatformConfig()
    result = StageResult(source)
    with warehouse.source_lock(data_dir, source):
        warehouse.recover(data_dir, source)
        check_roots(source, roots, config_file)
        writers = {
            t: warehouse.PartitionWriter(
                data_dir,
                t,
                source,
                row_group_size=warehouse.HAND_FRAMES_ROW_GROUP if t == "hand_frames" else None,
            )
            for t in SOURCE_TABLES
        }
        try:
            _read_into(writers, source, roots, result, progress, config)
            total = result.recordings + len(result.quarantined)
            if (
                max_quarantine_fraction is not None
                and total
                and len(result.quarantined) > (max_quarantine_fraction * total)
            ):
                reasons = "; ".join(f"{q.file}: {q.reason}" for q in result.quarantined[:3])
                raise IngestError(
                    source,
                    f"{len(result.quarantined)} of {total} recordings quarantined, more than the allowed "
                    f"{max_quarantine_fraction:.0%} (first: {reasons})",
                    "fix the files or the reader options (is this the right --source for the folder?), "
                    "or raise max_quarantine_fraction; nothing of the source was published",
                )
            result.published = warehouse.publish(data_dir, source, list(writers.values()))
        except BaseException:
            for w in writers.values():
                w.abort()
            raise
    return result


def _read_into(
    writers: dict[str, warehouse.PartitionWriter],
    source: str,
    roots: list[SourceRoot],
    result: StageResult,
    progress: Callable[[str], None] | None,
    config: PlatformConfig,
) -> None:
    """The read pass: every table's rows into its writer's temp folder (frames in batches)."""
    frames_w = writers["hand_frames"]
    rec_rows: list[dict] = []
    prim_rows: list[dict] = []
    score_rows: list[dict] = []
    batch: list[pa.Table] = []
    batch_rows = 0
    for name, data in iter_source(source, roots, result.quarantined.append):
        try:
            rec, prims, t, scores = _recording_tables(data)
        except (UnicodeEncodeError, pa.ArrowInvalid) as e:
            result.quarantined.append(
                _quarantine(source, None, data.recording_id, f"cannot be stored: {type(e).__name__}: {e}")
            )
            continue
        rec_rows.append(rec)
        prim_rows += prims
        score_rows += scores
        batch.append(t)
        batch_rows += t.num_rows
        result.recordings += 1
        result.frames += t.num_rows
        result.primitives += len(prims)
        result.readers[name] = result.readers.get(name, 0) + 1
        if progress:
            progress(data.recording_id)
        if batch_rows >= FLUSH_ROWS:
            frames_w.write(pa.concat_tables(batch))
            batch, batch_rows = [], 0
    if batch:
        frames_w.write(pa.concat_tables(batch))
    recs = _records_table(rec_rows, "recordings")
    writers["recordings"].write(recs)
    prims_t = _records_table(prim_rows, "primitives")
    writers["primitives"].write(prims_t.sort_by([("recording_id", "ascending"), ("t_start", "ascending")]))
    writers["primitive_scores"].write(_records_table(score_rows, "primitive_scores"))
    writers["quarantine"].write(_records_table([q.model_dump() for q in result.quarantined], "quarantine"))
    writers["splits"].write(compute_splits(recs, config))
    writers["tasks"].write(tasks_table(recs))
    writers["license_manifest"].write(_records_table([LICENSES[source].model_dump()], "license_manifest"))


def write_license_manifest(data_dir: str | Path, source: str) -> int:
    row = LICENSES[source].model_dump()
    with warehouse.source_lock(data_dir, source):
        return warehouse.write_partition(
            data_dir, "license_manifest", source, _records_table([row], "license_manifest")
        )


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


def write_splits(data_dir: str | Path, source: str, config: PlatformConfig) -> pa.Table:
    with warehouse.source_lock(data_dir, source):
        recs = warehouse.read_table(data_dir, "recordings", [source])
        t = compute_splits(recs, config)
        warehouse.write_partition(data_dir, "splits", source, t)
    return t


def split_counts(t: pa.Table) -> dict[str, int]:
    vc = pc.value_counts(t.column("split")).to_pylist() if t.num_rows else []
    return {d["values"]: d["counts"] for d in vc}
