"""The warehouse rows a picture of one recording needs, read with a filter (never a whole table)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from openego_assets import shards, warehouse
from openego_assets.arrow_utils import fixed_to_numpy
from openego_assets.render.overlay import Frame
from schemas.joints import NUM_JOINTS
from schemas.tables import TABLES

# Written by the primitive scorer when it has run; absent otherwise (the viewer shows no scores).
SCORES_TABLE = "primitive_scores"


def _rows(data_dir: str | Path, table: str, source: str, recording_id: str) -> list[dict[str, Any]]:
    parts = [
        warehouse.read_parquet(f, schema=TABLES[table], filters=[("recording_id", "=", recording_id)])
        for f in warehouse.table_files(data_dir, table, source)  # every shard's files (local or s3://)
    ]
    return [row for t in parts for row in t.to_pylist()]


def recording_row(data_dir: str | Path, source: str, recording_id: str) -> dict[str, Any] | None:
    rows = _rows(data_dir, "recordings", source, recording_id)
    return rows[0] if rows else None


def recording_primitives(data_dir: str | Path, source: str, recording_id: str) -> list[dict[str, Any]]:
    rows = _rows(data_dir, "primitives", source, recording_id)
    return sorted(rows, key=lambda r: (r["t_start"], r["t_end"], r["primitive_id"]))


def primitive_scores(data_dir: str | Path, source: str, recording_id: str) -> dict[str, dict[str, float]]:
    """The numeric scores of a recording's primitives (`primitive_scores`), by primitive id."""
    out: dict[str, dict[str, float]] = {}
    for row in _rows(data_dir, SCORES_TABLE, source, recording_id):
        vals = {
            k: float(v)
            for k, v in row.items()
            if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
        }
        out.setdefault(row["primitive_id"], {}).update(vals)
    return out


def frames_of(table: pa.Table) -> list[Frame]:
    """Frames of a hand_frames table (the serving columns or the warehouse's)."""
    n = table.num_rows
    if n == 0:
        return []
    j = {h: fixed_to_numpy(table[f"{h}_joints"], (NUM_JOINTS, 3), np.float32) for h in ("left", "right")}
    v = {h: fixed_to_numpy(table[f"{h}_visible"], (NUM_JOINTS,), bool) for h in ("left", "right")}
    ts = table["t_s"].to_numpy()
    return [Frame(float(ts[i]), {h: j[h][i] for h in j}, {h: v[h][i] for h in v}) for i in range(n)]


def frame_at(table: pa.Table, k: int) -> Frame:
    """Row `k` of a hand_frames table as a Frame (decodes the columns, builds one Frame)."""
    if not 0 <= k < table.num_rows:
        raise IndexError(f"frame {k} of {table.num_rows}")
    j = {h: fixed_to_numpy(table[f"{h}_joints"], (NUM_JOINTS, 3), np.float32)[k] for h in ("left", "right")}
    v = {h: fixed_to_numpy(table[f"{h}_visible"], (NUM_JOINTS,), bool)[k] for h in ("left", "right")}
    return Frame(float(table["t_s"][k].as_py()), j, v)


def recording_frames(
    data_dir: str | Path, source: str, recording_id: str, t_start: float, t_end: float
) -> pa.Table:
    """hand_frames rows of one recording with t_start <= t_s <= t_end, in frame order."""
    filters = [("recording_id", "=", recording_id), ("t_s", ">=", t_start), ("t_s", "<=", t_end)]
    parts = [  # the recording's shard only (local or s3:// files)
        warehouse.read_parquet(f, schema=TABLES["hand_frames"], filters=filters)
        for f in warehouse.table_files(data_dir, "hand_frames", source, shards.recording_shard(recording_id))
    ]
    if not parts:
        return TABLES["hand_frames"].empty_table()
    return pa.concat_tables(parts).sort_by("frame_index")


def sample_indices(n: int, k: int) -> list[int]:
    """`k` frame indices spread over `n` frames (first and last included)."""
    if n <= 0:
        return []
    if n <= k:
        return list(range(n))
    return sorted({int(round(x)) for x in np.linspace(0, n - 1, k)})
