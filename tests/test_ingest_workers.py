"""`openego ingest --workers N` and `--shard K`: the real command line on a native HOT3D sample."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

from openego_assets import shards, warehouse
from openego_assets.samples import write_samples

OPENEGO = str(Path(sys.executable).parent / "openego")
ENV = os.environ | {"COLUMNS": "200", "NO_COLOR": "1"}
# Sort keys per table: rows compared in a fixed order, whatever order the shards were written in.
ORDER = {
    "recordings": ["recording_id"],
    "hand_frames": ["recording_id", "frame_index"],
    "primitives": ["recording_id", "t_start", "primitive_id"],
    "splits": ["recording_id"],
    "license_manifest": ["source"],
}


def _ingest(root, data_dir, *extra):
    p = subprocess.run(
        [OPENEGO, "ingest", "--source", "hot3d", "--root", str(root), "--data-dir", str(data_dir), *extra],
        capture_output=True,
        text=True,
        timeout=300,
        env=ENV,
    )
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-3000:]
    return p


def _tables(data_dir):
    return {
        t: warehouse.read_table(data_dir, t).sort_by([(c, "ascending") for c in k]) for t, k in ORDER.items()
    }


def _same(a, b) -> bool:
    """Equal tables, NaN equal to NaN (an invisible joint is NaN in both)."""
    if a.schema != b.schema or a.num_rows != b.num_rows:
        return False
    for name in a.column_names:
        x, y = a.column(name).combine_chunks(), b.column(name).combine_chunks()
        while pa.types.is_fixed_size_list(x.type):
            if not x.is_valid().equals(y.is_valid()):
                return False
            x, y = x.flatten(), y.flatten()
        if pa.types.is_floating(x.type):
            if not np.array_equal(
                x.to_numpy(zero_copy_only=False), y.to_numpy(zero_copy_only=False), equal_nan=True
            ):
                return False
        elif not x.equals(y):
            return False
    return True


@pytest.fixture(scope="module")
def hot3d_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("hot3d") / "root"
    write_samples("hot3d", root, seed=3)
    return root


def test_two_workers_give_the_same_rows_as_one(hot3d_root, tmp_path):
    one, two = tmp_path / "one", tmp_path / "two"
    _ingest(hot3d_root, one, "--workers", "1")
    _ingest(hot3d_root, two, "--workers", "2")
    a, b = _tables(one), _tables(two)
    assert a["recordings"].num_rows >= 2 and a["hand_frames"].num_rows > 0
    for t in ORDER:
        assert _same(a[t], b[t]), t
    # More than one shard holds rows, so the two workers really split the source.
    assert len({f.parent for f in warehouse.table_files(two, "recordings", "hot3d")}) > 1


def test_shard_option_ingests_that_shard_only(hot3d_root, tmp_path):
    data_dir = tmp_path / "wh"
    ids = [
        r["recording_id"]
        for r in _tables_after(hot3d_root, tmp_path / "all")["recordings"]
        .select(["recording_id"])
        .to_pylist()
    ]
    shard = shards.recording_shard(ids[0])
    _ingest(hot3d_root, data_dir, "--shard", str(shard))
    got = warehouse.read_table(data_dir, "recordings")["recording_id"].to_pylist()
    assert sorted(got) == sorted(r for r in ids if shards.recording_shard(r) == shard)
    manifests = sorted(p.parent.name for p in (data_dir / "warehouse" / "_manifests").rglob("manifest.json"))
    assert manifests == [warehouse.shard_name(shard)]
    p = subprocess.run(
        [OPENEGO, "ingest", "--source", "hot3d", "--root", str(hot3d_root), "--data-dir", str(data_dir)]
        + ["--shard", "4"],
        capture_output=True,
        text=True,
        timeout=120,
        env=ENV,
    )
    assert p.returncode != 0 and "hot3d has shards 0..3" in p.stdout + p.stderr


def _tables_after(root, data_dir):
    _ingest(root, data_dir)
    return _tables(data_dir)
