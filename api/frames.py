"""Joints of a clip, served from a frame cache built from the warehouse's hand_frames.

The warehouse keeps hand_frames as Parquet with big row groups (16,384 rows, ~10 MB of nested
lists): decoding one costs ~50-130 ms here, far over a clip's budget. So per source we keep a
serving copy, <data-dir>/api/frames/<source>-<fingerprint>.arrow: an Arrow IPC file of small
LZ4-compressed record batches (at most FRAME_BATCH_ROWS rows), sorted by (recording_id, frame_index),
memory-mapped, plus each recording's row range. A clip then decodes one or two small batches.
The copy is rebuilt only for sources whose Parquet files changed; the warehouse is only read.
"""

from __future__ import annotations

import bisect
import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from api.locks import build_lock
from openego_assets import warehouse
from openego_assets.atomic import atomic_path
from schemas.tables import HAND_FRAMES

FRAME_COLUMNS = ["frame_index", "t_s", "left_joints", "right_joints", "left_visible", "right_visible"]
FRAME_SCHEMA = pa.schema([HAND_FRAMES.field(c) for c in FRAME_COLUMNS])
FRAME_BATCH_ROWS = 1024
_CACHE_FORMAT = 2


def frames_dir(data_dir: str | Path) -> Path:
    return Path(data_dir) / "api" / "frames"


def source_files(data_dir: str | Path, source: str) -> list[Path]:
    return warehouse.table_files(data_dir, "hand_frames", source)


def sources_with_frames(data_dir: str | Path) -> list[str]:
    files = warehouse.table_files(data_dir, "hand_frames")
    return sorted({str(f).split("/source=", 1)[1].split("/", 1)[0] for f in files})


def frames_fingerprint(data_dir: str | Path, files: list[Path]) -> str:
    h = hashlib.sha256(f"format={_CACHE_FORMAT}|batch={FRAME_BATCH_ROWS}".encode())
    for f in files:
        h.update(f"{warehouse.file_signature(data_dir, f)}\n".encode())
    return h.hexdigest()[:20]


def _is_sorted(files: list[Path]) -> bool:
    """Whether the partition is in (recording_id, frame_index) order (reads only those two columns)."""
    parts = [warehouse.read_parquet(f, columns=["recording_id", "frame_index"]) for f in files]
    if not parts:
        return True
    t = pa.concat_tables(parts)
    rid = t["recording_id"].to_numpy(zero_copy_only=False)
    fi = t["frame_index"].to_numpy()
    if len(rid) < 2:
        return True
    same = rid[1:] == rid[:-1]
    return bool(np.all((rid[1:] > rid[:-1]) | (same & (fi[1:] > fi[:-1]))))


def _batches(files: list[Path]):
    """Batches of at most FRAME_BATCH_ROWS rows, fresh arrays (no slices), in sorted order."""
    cols = ["recording_id", *FRAME_COLUMNS]
    if _is_sorted(files):  # the warehouse's promise: stream it with bounded memory
        for f in files:
            yield from warehouse.parquet_file(f).iter_batches(batch_size=FRAME_BATCH_ROWS, columns=cols)
        return
    table = pa.concat_tables(
        warehouse.read_parquet(f, columns=cols) for f in files
    )  # not sorted: sort it all
    order = pc.sort_indices(table, [("recording_id", "ascending"), ("frame_index", "ascending")])
    for k in range(0, table.num_rows, FRAME_BATCH_ROWS):
        yield from table.take(order[k : k + FRAME_BATCH_ROWS]).combine_chunks().to_batches()


def build_serving_frames(data_dir: str | Path, source: str) -> Path:
    """Write (or reuse) the serving copy of one source's hand_frames; returns its path."""
    files = source_files(data_dir, source)
    out_dir = frames_dir(data_dir)
    final = out_dir / f"{source}-{frames_fingerprint(data_dir, files)}.arrow"
    if final.exists():
        return final
    with build_lock(out_dir / f".{source}.build.lock"):  # one builder across worker processes
        if final.exists():
            return final
        return _build_serving_frames(files, out_dir, source, final)


def _build_serving_frames(files: list[Path], out_dir: Path, source: str, final: Path) -> Path:
    rids: list[str] = []
    starts: list[int] = []
    row = 0
    with atomic_path(final) as tmp:
        opts = pa.ipc.IpcWriteOptions(compression="lz4")
        with pa.OSFile(str(tmp), "wb") as sink, pa.ipc.new_file(sink, FRAME_SCHEMA, options=opts) as w:
            for batch in _batches(files):
                if batch.num_rows == 0:
                    continue
                ids = batch.column(0).to_numpy(zero_copy_only=False)
                for i in [0, *(np.flatnonzero(ids[1:] != ids[:-1]) + 1).tolist()]:
                    if not rids or rids[-1] != ids[i]:  # a recording starts at this row
                        rids.append(str(ids[i]))
                        starts.append(row + i)
                row += batch.num_rows
                frames = pa.Table.from_batches([batch]).select(FRAME_COLUMNS).cast(FRAME_SCHEMA)
                w.write_table(frames)
        rows = pa.table(
            {
                "recording_id": pa.array(rids, pa.string()),
                "row_start": pa.array(starts, pa.int64()),
                "row_end": pa.array([*starts[1:], row], pa.int64()),
            }
        )
        # The row index goes in first, then the frames: a reader finding the frames finds their index.
        with atomic_path(final.with_suffix(".rows.parquet")) as rows_tmp:
            pq.write_table(rows, rows_tmp)
    for old in out_dir.glob(f"{source}-*.arrow"):
        if old != final:
            old.unlink(missing_ok=True)  # open readers keep their mapping
            old.with_suffix(".rows.parquet").unlink(missing_ok=True)
    return final


@dataclass
class _SourceFrames:
    reader: pa.ipc.RecordBatchFileReader
    batch_start: np.ndarray  # first row of each record batch
    rids: list[str]
    row_start: np.ndarray
    row_end: np.ndarray


class ServingFrames:
    """Frames of clips from the per-source serving copies (built or reused at construction)."""

    def __init__(self, data_dir: str | Path):
        self.data_dir = Path(data_dir)
        self.fingerprint = "|".join(
            f"{s}:{frames_fingerprint(data_dir, source_files(data_dir, s))}"
            for s in sources_with_frames(data_dir)
        )
        self._sources: dict[str, _SourceFrames] = {}
        for source in sources_with_frames(data_dir):
            path = build_serving_frames(data_dir, source)
            rows = pq.read_table(path.with_suffix(".rows.parquet"))
            reader = pa.ipc.open_file(pa.memory_map(str(path)))
            sizes = [reader.get_batch(i).num_rows for i in range(reader.num_record_batches)]
            self._sources[source] = _SourceFrames(
                reader,
                np.cumsum([0, *sizes])[:-1],
                rows["recording_id"].to_pylist(),
                rows["row_start"].to_numpy(),
                rows["row_end"].to_numpy(),
            )

    def read(self, source: str, recording_id: str, t_start: float, t_end: float) -> pa.Table:
        """Frames of `recording_id` with t_start <= t_s <= t_end, by frame_index."""
        sf = self._sources.get(source)
        if sf is None:
            return FRAME_SCHEMA.empty_table()
        i = bisect.bisect_left(sf.rids, recording_id)
        if i == len(sf.rids) or sf.rids[i] != recording_id:
            return FRAME_SCHEMA.empty_table()
        a, b = int(sf.row_start[i]), int(sf.row_end[i])
        first, last = np.searchsorted(sf.batch_start, [a, b - 1], side="right") - 1
        batches = [sf.reader.get_batch(int(k)) for k in range(first, last + 1)]
        t = pa.Table.from_batches(batches, schema=FRAME_SCHEMA).slice(a - int(sf.batch_start[first]), b - a)
        # Frames are in time order: the span is a slice. (No filter/take here: pyarrow 26 returns
        # garbage for filter/take on a *sliced* nested fixed-size list.)
        ts = t.column("t_s").to_numpy()
        i0 = int(np.searchsorted(ts, t_start, side="left"))
        i1 = int(np.searchsorted(ts, t_end, side="right"))
        return t.slice(i0, max(0, i1 - i0))
