"""Joints of a clip, read from the hand_frames Parquet files touching only the row groups needed.

The files are sorted by (recording_id, frame_index) and carry row-group min/max statistics; at
startup we keep, per source, each row group's recording_id range (footers only), so a clip reads
the one or two row groups that hold its recording, and within them its time span.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from openego_assets import warehouse
from schemas.tables import HAND_FRAMES

FRAME_COLUMNS = ["frame_index", "t_s", "left_joints", "right_joints", "left_visible", "right_visible"]
FRAME_SCHEMA = pa.schema([HAND_FRAMES.field(c) for c in FRAME_COLUMNS])


@dataclass(frozen=True)
class _RowGroup:
    min_rid: str
    max_rid: str
    file: Path
    index: int


class FrameStore:
    """Row-group map of the hand_frames table; `read` returns a clip's frames as Arrow."""

    def __init__(self, data_dir: str | Path):
        self.data_dir = Path(data_dir)
        self._groups: dict[str, list[_RowGroup]] = {}
        self._mins: dict[str, list[str]] = {}
        self._reach: dict[str, list[str]] = {}  # running max of max_rid: where a backward scan may stop
        self._meta: dict[Path, pq.FileMetaData] = {}
        base = warehouse.table_dir(data_dir, "hand_frames")
        for part in sorted(base.glob("source=*")):
            source = part.name.split("=", 1)[1]
            groups = []
            for f in sorted(part.glob("*.parquet")):
                meta = pq.read_metadata(f)
                self._meta[f] = meta
                col = meta.schema.names.index("recording_id")
                for i in range(meta.num_row_groups):
                    rg = meta.row_group(i)
                    st = rg.column(col).statistics
                    if rg.num_rows == 0:
                        continue
                    if st is None or not st.has_min_max:
                        groups.append(_RowGroup("", "\U0010ffff", f, i))  # no stats: always read
                    else:
                        groups.append(_RowGroup(st.min, st.max, f, i))
            groups.sort(key=lambda g: (g.min_rid, str(g.file), g.index))
            self._groups[source] = groups
            self._mins[source] = [g.min_rid for g in groups]
            reach, top = [], ""
            for g in groups:
                top = max(top, g.max_rid)
                reach.append(top)
            self._reach[source] = reach

    def row_groups(self, source: str, recording_id: str) -> list[_RowGroup]:
        groups = self._groups.get(source, [])
        reach = self._reach.get(source, [])
        i = bisect.bisect_right(self._mins.get(source, []), recording_id) - 1
        found = []
        while i >= 0 and reach[i] >= recording_id:
            if groups[i].max_rid >= recording_id:
                found.append(groups[i])
            i -= 1
        return found[::-1]

    def read(self, source: str, recording_id: str, t_start: float, t_end: float) -> pa.Table:
        """Frames of `recording_id` with t_start <= t_s <= t_end, by frame_index."""
        parts = []
        by_file: dict[Path, list[int]] = {}
        for g in self.row_groups(source, recording_id):
            by_file.setdefault(g.file, []).append(g.index)
        for f, idx in by_file.items():
            pf = pq.ParquetFile(f, metadata=self._meta[f])
            t = pf.read_row_groups(idx, columns=["recording_id", *FRAME_COLUMNS])
            mask = pc.and_(
                pc.equal(t["recording_id"], recording_id),
                pc.and_(pc.greater_equal(t["t_s"], t_start), pc.less_equal(t["t_s"], t_end)),
            )
            parts.append(t.filter(mask).select(FRAME_COLUMNS))
        if not parts:
            return FRAME_SCHEMA.empty_table()
        out = pa.concat_tables(parts).cast(FRAME_SCHEMA)
        return out.sort_by("frame_index")


def fixed_to_numpy(col: pa.ChunkedArray | pa.Array, shape: tuple[int, ...], dtype) -> np.ndarray:
    """A column of fixed-size lists (joints or masks) as one (n, *shape) array."""
    if isinstance(col, pa.ChunkedArray):
        col = col.combine_chunks()
    vals = col
    while pa.types.is_list(vals.type) or pa.types.is_fixed_size_list(vals.type):
        vals = vals.flatten()
    return np.asarray(vals.to_numpy(zero_copy_only=False), dtype).reshape((len(col), *shape))
