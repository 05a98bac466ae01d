"""From native files to warehouse tables: read, quarantine, stage, publish (plain Python, no Dagster).

The steps mirror the Dagster assets one to one:
- `stage_source`      -> raw_recordings: read every recording of a source, write `recordings` and
                         `quarantine`, stage frames and primitives under <data-dir>/staging/;
- `publish_hand_frames` -> hand_frames: staged frames -> sorted, row-grouped `hand_frames`;
- `publish_primitives`  -> primitives;
- `write_license_manifest`, `write_splits`.
Each writes whole partitions through temp folders and renames, so an interrupted run leaves the
previous warehouse as it was.
"""

from __future__ import annotations

import hashlib
import logging
import re
import shutil
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from openego_assets import warehouse
from openego_assets.errors import ReaderError
from openego_assets.licenses import LICENSES
from openego_assets.recording import RecordingData
from openego_assets.sources import get_reader
from openego_assets.sources.base import RecordingRef
from openego_assets.transforms.actors import infer_actor
from schemas.records import PlatformConfig, Primitive, QuarantineEntry, SourceRoot
from schemas.sources import SOURCE_IDS, Origin, Split
from schemas.tables import TABLES

log = logging.getLogger(__name__)
STAGE_FLUSH_ROWS = 250_000


@dataclass
class StageResult:
    source: str
    recordings: int = 0
    frames: int = 0
    primitives: int = 0
    quarantined: list[QuarantineEntry] = field(default_factory=list)
    readers: dict[str, int] = field(default_factory=dict)


def staging_dir(data_dir: str | Path) -> Path:
    return Path(data_dir) / "staging"


def _quarantine(source: str, ref: RecordingRef | None, file: str | Path, reason: str) -> QuarantineEntry:
    return QuarantineEntry(
        source=source,
        recording_id=ref.recording_id if ref else None,
        file=str(file),
        reason=reason,
        quarantined_at=datetime.now(UTC),
    )


def iter_source(
    source: str, roots: list[SourceRoot], on_quarantine: Callable[[QuarantineEntry], None]
) -> Iterator[tuple[str, RecordingData]]:
    """Yield (reader name, recording) for every good recording of `source` under its roots.

    A recording whose read fails goes to `on_quarantine` with the file and the reason; a root that
    does not exist is a configuration error and raises.
    """
    if source not in SOURCE_IDS:
        raise ValueError(f"unknown source {source!r}; expected one of {SOURCE_IDS}")
    refs: list[tuple[RecordingRef, object, str]] = []
    for root in roots:
        path = Path(root.root)
        if not path.exists():
            raise FileNotFoundError(f"{path}: root of source {source} (reader {root.reader}) does not exist")
        reader = get_reader(root.reader, **root.options)
        refs += [(ref, reader, root.reader) for ref in reader.discover(path) if ref.source == source]
    refs.sort(key=lambda r: r[0].recording_id)  # hand_frames is sorted by recording_id
    seen: set[str] = set()
    for ref, reader, name in refs:
        if ref.recording_id in seen:
            on_quarantine(_quarantine(source, ref, ref.path, f"duplicate recording id {ref.recording_id}"))
            continue
        try:
            data = reader.read(ref)  # type: ignore[attr-defined]
            data.validate(str(ref.path))
        except ReaderError as e:
            on_quarantine(_quarantine(source, ref, e.file, e.reason))
            continue
        except Exception as e:  # a reader bug or an unforeseen defect must not sink the source
            log.exception("reading %s failed", ref.path)
            on_quarantine(_quarantine(source, ref, ref.path, f"{type(e).__name__}: {e}"))
            continue
        if data.recording.source != source or data.recording_id != ref.recording_id:
            on_quarantine(
                _quarantine(
                    source, ref, ref.path, f"reader returned {data.recording_id} for {ref.recording_id}"
                )
            )
            continue
        seen.add(ref.recording_id)
        yield name, data


def derived_primitives(data: RecordingData) -> list[Primitive]:
    """A recording with no language of its own gets one primitive: its task over its whole span."""
    # A bare task id (HO-Cap's task_<n>: the id-to-name map is not published) is no language.
    if data.primitives or not data.recording.task or re.fullmatch(r"task_\d+", data.recording.task):
        return []
    f = data.frames
    t1 = float(f.t_s[-1]) if len(f) else 0.0
    return [
        Primitive(
            primitive_id=f"{data.recording_id}#task",
            recording_id=data.recording_id,
            t_start=0.0,
            t_end=t1,
            actor=infer_actor(f, 0.0, t1),
            objects=[o for o in data.extras.get("objects", []) if isinstance(o, str)],
            label=data.recording.task,
            origin=Origin.DERIVED.value,
        )
    ]


def _records_table(rows: list[dict], table: str) -> pa.Table:
    return pa.Table.from_pylist(rows, schema=TABLES[table])


def stage_source(
    data_dir: str | Path, source: str, roots: list[SourceRoot], progress: Callable[[str], None] | None = None
) -> StageResult:
    """Read a source; write `recordings` and `quarantine`; stage frames and primitives."""
    result = StageResult(source)
    stage = staging_dir(data_dir)
    # Staged exactly as published (sorted, same row groups) so that publishing is a link, not a rewrite.
    frames_w = warehouse.PartitionWriter(
        stage, "hand_frames", source, row_group_size=warehouse.HAND_FRAMES_ROW_GROUP
    )
    prims_w = warehouse.PartitionWriter(stage, "primitives", source)
    rec_rows: list[dict] = []
    prim_rows: list[dict] = []
    batch: list[pa.Table] = []
    batch_rows = 0
    try:
        for name, data in iter_source(source, roots, result.quarantined.append):
            rec_rows.append(data.recording.model_dump())
            prims = data.primitives + derived_primitives(data)
            prim_rows += [p.model_dump() for p in prims]
            t = warehouse.hand_frames_to_arrow(data.recording_id, data.frames)
            batch.append(t)
            batch_rows += t.num_rows
            result.recordings += 1
            result.frames += t.num_rows
            result.primitives += len(prims)
            result.readers[name] = result.readers.get(name, 0) + 1
            if progress:
                progress(data.recording_id)
            if batch_rows >= STAGE_FLUSH_ROWS:
                frames_w.write(pa.concat_tables(batch))
                batch, batch_rows = [], 0
        if batch:
            frames_w.write(pa.concat_tables(batch))
        prims_w.write(_records_table(prim_rows, "primitives"))
        q_rows = [q.model_dump() for q in result.quarantined]
        # Staging first; the warehouse partitions only once everything was read.
        frames_w.commit()
        prims_w.commit()
    except BaseException:
        frames_w.abort()
        prims_w.abort()
        raise
    warehouse.write_partition(data_dir, "recordings", source, _records_table(rec_rows, "recordings"))
    warehouse.write_partition(data_dir, "quarantine", source, _records_table(q_rows, "quarantine"))
    return result


def _staged_files(data_dir: str | Path, table: str, source: str) -> list[Path]:
    d = warehouse.partition_dir(staging_dir(data_dir), table, source)
    if not d.exists():
        raise FileNotFoundError(f"{d}: nothing staged for {source}; materialize raw_recordings first")
    return sorted(d.glob("*.parquet"))


def publish_hand_frames(data_dir: str | Path, source: str) -> int:
    """Staged frames -> `hand_frames`, sorted by (recording_id, frame_index), row groups of ~16k rows.

    `stage_source` writes the frames in that order already; then the staged files become the
    partition as they are (checked, not assumed). Otherwise they are sorted and rewritten.
    """
    files = _staged_files(data_dir, "hand_frames", source)
    sorted_already = _frames_sorted(files)
    with warehouse.partition_writer(
        data_dir, "hand_frames", source, row_group_size=warehouse.HAND_FRAMES_ROW_GROUP
    ) as w:
        for f in files:
            if sorted_already:
                w.add_file(f)
                continue
            t = pq.read_table(f, schema=TABLES["hand_frames"])
            w.write(t.sort_by([("recording_id", "ascending"), ("frame_index", "ascending")]))
    return w.rows


def _frames_sorted(files: list[Path]) -> bool:
    """Whether the files' rows, in file order, are strictly increasing in (recording_id, frame_index)."""
    last: tuple[str, int] | None = None
    for f in files:
        meta = pq.read_metadata(f)
        if meta.num_row_groups and meta.row_group(0).num_rows > warehouse.HAND_FRAMES_ROW_GROUP:
            return False  # staged by an older version with other row groups: rewrite
        t = pq.read_table(f, columns=["recording_id", "frame_index"])
        if t.num_rows == 0:
            continue
        rid = t["recording_id"].combine_chunks()
        if isinstance(rid.type, pa.DictionaryType):
            rid = rid.dictionary_decode()
        fi = t["frame_index"].combine_chunks()
        if t.num_rows > 1:
            a, b = rid[:-1], rid[1:]
            same = pc.equal(a, b)
            ok = pc.and_(pc.less_equal(a, b), pc.or_(pc.invert(same), pc.less(fi[:-1], fi[1:])))
            if not pc.all(ok).as_py():
                return False
        first = (rid[0].as_py(), fi[0].as_py())
        if last is not None and first <= last:
            return False
        last = (rid[-1].as_py(), fi[-1].as_py())
    return True


def publish_primitives(data_dir: str | Path, source: str) -> int:
    files = _staged_files(data_dir, "primitives", source)
    tables = [pq.read_table(f, schema=TABLES["primitives"]) for f in files]
    t = pa.concat_tables(tables) if tables else TABLES["primitives"].empty_table()
    t = t.sort_by([("recording_id", "ascending"), ("t_start", "ascending")])
    return warehouse.write_partition(data_dir, "primitives", source, t)


def write_license_manifest(data_dir: str | Path, source: str) -> int:
    row = LICENSES[source].model_dump()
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
    recs = warehouse.read_table(data_dir, "recordings", [source])
    t = compute_splits(recs, config)
    warehouse.write_partition(data_dir, "splits", source, t)
    return t


def clear_staging(data_dir: str | Path, source: str) -> None:
    for table in ("hand_frames", "primitives"):
        shutil.rmtree(warehouse.partition_dir(staging_dir(data_dir), table, source), ignore_errors=True)


def split_counts(t: pa.Table) -> dict[str, int]:
    vc = pc.value_counts(t.column("split")).to_pylist() if t.num_rows else []
    return {d["values"]: d["counts"] for d in vc}
