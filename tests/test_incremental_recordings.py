"""Per-recording reuse inside a changed shard: only new or changed recordings go through the reader,
the others' published rows are copied, and the shard's tables equal those of a forced full read."""

import os
import shutil

import pyarrow as pa
import pyarrow.compute as pc
import pytest

from openego_assets import ingest, shards, warehouse
from openego_assets.sources.egodex import EgoDexReader
from schemas.records import SourceRoot

# The tables a recording's read produces, and those derived from the shard's recordings.
COMPARED = ("recordings", "hand_frames", "primitives", "primitive_scores", "splits", "tasks")
SHARED = "shared_calibration.json"


@pytest.fixture(params=[None, 1, 2], ids=["parts-default", "part-per-recording", "parts-of-2"])
def egodex_root(egodex_sample, tmp_path, monkeypatch, request):
    # One shard holds every recording, so a changed one has neighbours to reuse. hand_frames parts
    # as the ingest cuts them (the 6 recordings in one part or two), one per recording (every
    # unchanged part taken whole), or of ~2 (parts taken whole and parts rewritten, mixed).
    monkeypatch.setitem(shards.SHARD_COUNTS, "egodex", 1)
    if request.param is not None:
        monkeypatch.setattr(ingest, "PART_RECORDINGS", request.param)
    root = tmp_path / "root"
    shutil.copytree(egodex_sample, root)
    return root


def _roots(root):
    return [SourceRoot(reader="egodex", root=str(root))]


def _ids(data_dir):
    return warehouse.read_table(data_dir, "recordings", ["egodex"])["recording_id"].to_pylist()


def _nan_as_value(arr: pa.Array) -> pa.Array:
    """The array with NaN floats (at any depth of fixed-size lists) as one ordinary value, so that
    `equals` (where NaN != NaN, even for a table against itself) compares the invisible joints too."""
    if pa.types.is_floating(arr.type):
        return pc.if_else(pc.is_nan(arr), pa.scalar(-1e30, arr.type), arr)
    if pa.types.is_fixed_size_list(arr.type):
        size = arr.type.list_size
        values = arr.values.slice(arr.offset * size, len(arr) * size)  # `values` ignores the offset
        return pa.FixedSizeListArray.from_arrays(_nan_as_value(values), size, mask=arr.is_null())
    return arr


def _comparable(t: pa.Table) -> pa.Table:
    cols = [_nan_as_value(c.combine_chunks()) for c in t.columns]
    return pa.Table.from_arrays(cols, names=t.column_names)


def _assert_same_as_a_forced_full_read(data_dir, root, tmp_path):
    full = tmp_path / "full"
    ingest.ingest_source(full, "egodex", _roots(root), force=True)
    for table in COMPARED:
        got = warehouse.read_table(data_dir, table, ["egodex"], shard=0)
        want = warehouse.read_table(full, table, ["egodex"], shard=0)
        assert got.num_rows == want.num_rows > 0, table
        assert got.schema == want.schema, table
        assert _comparable(got).equals(_comparable(want)), table  # same rows in the same order
    # The same parts, cut at the same recordings, with the same check statistics.
    parts = [warehouse.read_manifest(d, "egodex", 0)["hand_frames_parts"] for d in (data_dir, full)]
    assert [p["recordings"] for p in parts[0]] == [p["recordings"] for p in parts[1]]
    assert [p["stats"] for p in parts[0]] == [p["stats"] for p in parts[1]]


def _touch_hdf5(root, native_id):
    """New bytes in the episode's HDF5 file (same size: a flipped attribute byte is too subtle to
    find, so change the mtime instead, which the manifest records)."""
    h5 = root / f"{native_id}.hdf5"
    st = h5.stat()
    os.utime(h5, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000_000))


def test_a_changed_recording_is_the_only_one_read_and_the_shard_equals_a_full_read(
    egodex_root, tmp_path, egodex_reads
):
    data_dir = tmp_path / "wh"
    first = ingest.ingest_source(data_dir, "egodex", _roots(egodex_root))
    assert first.recordings == 6 and first.reused == 0 and len(egodex_reads) == 6
    manifest = warehouse.read_manifest(data_dir, "egodex", 0)
    assert sorted(manifest["recording_digests"]) == sorted(_ids(data_dir))
    egodex_reads.clear()
    changed = "egodex/test/basic_pick_place/4"

    def labels():
        prims = warehouse.read_table(data_dir, "primitives", ["egodex"]).to_pylist()
        return sorted(r["label"] for r in prims if r["recording_id"] == changed)

    before = labels()
    ann = egodex_root / "annotations" / "test" / "basic_pick_place" / "4.json"
    ann.write_text(ann.read_text().replace('"label": "', '"label": "now '))  # new words
    res = ingest.ingest_source(data_dir, "egodex", _roots(egodex_root))
    assert egodex_reads == [changed]
    assert res.shards == {0: "read"} and (res.recordings, res.reused) == (6, 5)
    manifest = warehouse.read_manifest(data_dir, "egodex", 0)
    assert (manifest["recordings_read"], manifest["recordings_reused"]) == (1, 5)
    assert labels() != before and any(label.startswith("now ") for label in labels())
    _assert_same_as_a_forced_full_read(data_dir, egodex_root, tmp_path)


def test_a_new_recording_is_read_alone_and_a_removed_one_disappears(egodex_root, tmp_path, egodex_reads):
    data_dir = tmp_path / "wh"
    gone = "egodex/part1/basic_pick_place/2"
    h5 = egodex_root / "part1" / "basic_pick_place" / "2.hdf5"
    kept = tmp_path / "kept.hdf5"
    shutil.move(h5, kept)
    ingest.ingest_source(data_dir, "egodex", _roots(egodex_root))
    assert gone not in _ids(data_dir) and len(_ids(data_dir)) == 5
    egodex_reads.clear()
    shutil.move(kept, h5)  # it comes (back) as a new recording
    res = ingest.ingest_source(data_dir, "egodex", _roots(egodex_root))
    assert egodex_reads == [gone] and (res.recordings, res.reused) == (6, 5)
    _assert_same_as_a_forced_full_read(data_dir, egodex_root, tmp_path / "a")
    egodex_reads.clear()
    (egodex_root / "part1" / "add_remove_lid" / "0.hdf5").unlink()
    res = ingest.ingest_source(data_dir, "egodex", _roots(egodex_root))
    assert egodex_reads == [] and (res.recordings, res.reused) == (5, 5)
    ids = _ids(data_dir)
    assert "egodex/part1/add_remove_lid/0" not in ids and len(ids) == 5
    for table in ("hand_frames", "primitives", "primitive_scores", "splits", "tasks"):
        t = warehouse.read_table(data_dir, table, ["egodex"])
        assert "egodex/part1/add_remove_lid/0" not in set(t["recording_id"].to_pylist()), table
    _assert_same_as_a_forced_full_read(data_dir, egodex_root, tmp_path / "b")


def test_a_changed_shared_file_rereads_every_recording_that_names_it(
    egodex_root, tmp_path, egodex_reads, monkeypatch
):
    """A file several recordings name (a calibration beside the root) is in each one's digest."""
    users = {"egodex/part1/add_remove_lid/0", "egodex/test/basic_pick_place/4"}
    (egodex_root / SHARED).write_text('{"fx": 736.6}')
    real_discover = EgoDexReader.discover

    def discover(self, root):
        for ref in real_discover(self, root):
            if ref.recording_id in users:
                ref.files["calibration"] = root / SHARED
            yield ref

    monkeypatch.setattr(EgoDexReader, "discover", discover)
    data_dir = tmp_path / "wh"
    ingest.ingest_source(data_dir, "egodex", _roots(egodex_root))
    egodex_reads.clear()
    (egodex_root / SHARED).write_text('{"fx": 736.7}')  # same size, new content: the hash sees it
    res = ingest.ingest_source(data_dir, "egodex", _roots(egodex_root))
    assert sorted(egodex_reads) == sorted(users) and (res.recordings, res.reused) == (6, 4)
    _assert_same_as_a_forced_full_read(data_dir, egodex_root, tmp_path)


def test_a_quarantined_recording_is_read_again_and_changed_options_read_everything(
    egodex_root, tmp_path, egodex_reads
):
    data_dir = tmp_path / "wh"
    bad = egodex_root / "part1" / "add_remove_lid" / "0.hdf5"
    good = bad.read_bytes()
    bad.write_bytes(good[:100])
    ingest.ingest_source(data_dir, "egodex", _roots(egodex_root))
    assert len(_ids(data_dir)) == 5
    assert warehouse.read_table(data_dir, "quarantine", ["egodex"]).num_rows == 1
    egodex_reads.clear()
    _touch_hdf5(egodex_root, "part1/basic_pick_place/2")  # the shard changed; the bad file did not
    res = ingest.ingest_source(data_dir, "egodex", _roots(egodex_root))
    # Not in the published recordings, so not reusable: read (and quarantined) again.
    assert sorted(egodex_reads) == ["egodex/part1/add_remove_lid/0", "egodex/part1/basic_pick_place/2"]
    assert (res.recordings, res.reused, len(res.quarantined)) == (5, 4, 1)
    assert warehouse.read_table(data_dir, "quarantine", ["egodex"]).num_rows == 1
    egodex_reads.clear()
    bad.write_bytes(good)  # repaired: read, and now in the tables
    res = ingest.ingest_source(data_dir, "egodex", _roots(egodex_root))
    assert egodex_reads == ["egodex/part1/add_remove_lid/0"] and (res.recordings, res.reused) == (6, 5)
    assert warehouse.read_table(data_dir, "quarantine", ["egodex"]).num_rows == 0
    _assert_same_as_a_forced_full_read(data_dir, egodex_root, tmp_path)
    egodex_reads.clear()
    roots = [SourceRoot(reader="egodex", root=str(egodex_root), options={"read_annotations": False})]
    res = ingest.ingest_source(data_dir, "egodex", roots)  # other reader options: nothing reusable
    assert len(egodex_reads) == 6 and res.reused == 0
    egodex_reads.clear()
    res = ingest.ingest_source(data_dir, "egodex", roots, force=True)  # --force egodex_reads everything
    assert len(egodex_reads) == 6 and res.reused == 0


def test_published_rows_that_cannot_be_read_back_fail_loudly_and_keep_the_shard(egodex_root, tmp_path):
    data_dir = tmp_path / "wh"
    ingest.ingest_source(data_dir, "egodex", _roots(egodex_root))
    (part,) = warehouse.table_files(data_dir, "primitive_scores", "egodex", 0)
    part.write_bytes(b"not parquet")
    before = sorted(p.name for p in warehouse.table_files(data_dir, "hand_frames", "egodex", 0))
    _touch_hdf5(egodex_root, "part1/basic_pick_place/2")
    with pytest.raises(
        ingest.IngestError, match=r"primitive_scores rows of shard 0 cannot be read back.*--force"
    ):
        ingest.ingest_source(data_dir, "egodex", _roots(egodex_root))
    assert sorted(p.name for p in warehouse.table_files(data_dir, "hand_frames", "egodex", 0)) == before
    res = ingest.ingest_source(data_dir, "egodex", _roots(egodex_root), force=True)
    assert res.reused == 0 and res.recordings == 6
    assert isinstance(warehouse.read_table(data_dir, "primitive_scores", ["egodex"]), pa.Table)


@pytest.fixture(scope="module")
def s3(tmp_path_factory):
    from tests.s3_server import S3Server

    with S3Server(tmp_path_factory.mktemp("moto")) as server:
        server.create_bucket("openego-incr")
        yield server


def test_reuse_reads_the_published_rows_back_from_an_s3_warehouse(
    egodex_root, tmp_path, egodex_reads, s3, monkeypatch
):
    from openego_assets import storage

    for k, v in s3.env.items():
        monkeypatch.setenv(k, v)
    data_dir = tmp_path / "data"
    storage.bind_warehouse(data_dir, "s3://openego-incr/wh")
    ingest.ingest_source(data_dir, "egodex", _roots(egodex_root))
    assert not list((data_dir / "warehouse").glob("hand_frames/**/*.parquet"))  # the rows are on S3
    egodex_reads.clear()
    changed = "egodex/test/basic_pick_place/0"
    ann = egodex_root / "annotations" / "test" / "basic_pick_place" / "0.json"
    ann.write_text(ann.read_text().replace('"label": "', '"label": "now '))
    res = ingest.ingest_source(data_dir, "egodex", _roots(egodex_root))
    assert egodex_reads == [changed] and (res.recordings, res.reused) == (6, 5)
    _assert_same_as_a_forced_full_read(data_dir, egodex_root, tmp_path)


def _part_inodes(data_dir) -> dict[tuple[str, ...], int]:
    """The hand_frames part files of shard 0 by the recordings they hold: their inodes."""
    folder = warehouse.shard_dir(data_dir, "hand_frames", "egodex", 0)
    parts = warehouse.read_manifest(data_dir, "egodex", 0)["hand_frames_parts"]
    return {tuple(p["recordings"]): (folder / p["file"]).stat().st_ino for p in parts}


def _ingested_in_parts_of_one_recording(tmp_path, egodex_sample, monkeypatch):
    """The EgoDex sample copied and ingested into one shard, a hand_frames part per recording:
    (native root, data dir)."""
    monkeypatch.setitem(shards.SHARD_COUNTS, "egodex", 1)
    monkeypatch.setattr(ingest, "PART_RECORDINGS", 1)
    root = tmp_path / "root"
    shutil.copytree(egodex_sample, root)
    data_dir = tmp_path / "wh"
    ingest.ingest_source(data_dir, "egodex", _roots(root))
    return root, data_dir


def test_unchanged_parts_are_taken_whole_and_only_the_changed_ones_rewritten(
    tmp_path, egodex_sample, monkeypatch
):
    """A part per recording: a re-ingest after one recording changed hard-links the five other
    parts (same files: nothing decoded or encoded) and writes one; the checks read no frames."""
    from orchestration.assets import ingestion

    root, data_dir = _ingested_in_parts_of_one_recording(tmp_path, egodex_sample, monkeypatch)
    before = _part_inodes(data_dir)
    assert len(before) == 6 and all(len(k) == 1 for k in before)
    _touch_hdf5(root, "part1/basic_pick_place/2")
    decoded: list[str] = []
    real_read = warehouse.read_parquet

    def read_parquet(f, **kwargs):
        if "hand_frames" in str(f):
            decoded.append(str(f))
        return real_read(f, **kwargs)

    monkeypatch.setattr(warehouse, "read_parquet", read_parquet)
    res = ingest.ingest_source(data_dir, "egodex", _roots(root))
    meta, checks, _ = ingestion._frames_checks(data_dir, ["egodex-000"])
    monkeypatch.setattr(warehouse, "read_parquet", real_read)
    assert (res.recordings, res.reused) == (6, 5) and decoded == []
    assert (res.parts_linked, res.parts_written) == (5, 1)
    after = _part_inodes(data_dir)
    assert after.keys() == before.keys()
    changed = ("egodex/part1/basic_pick_place/2",)
    assert after[changed] != before[changed]
    assert {k: v for k, v in after.items() if k != changed} == {
        k: v for k, v in before.items() if k != changed
    }
    assert meta["frames"] == warehouse.read_table(data_dir, "hand_frames", ["egodex"]).num_rows
    assert all(c.passed for c in checks.values())
    _assert_same_as_a_forced_full_read(data_dir, root, tmp_path)


def test_a_part_listing_that_does_not_match_the_files_is_not_trusted(tmp_path, egodex_sample, monkeypatch):
    """A shard whose part files are not those its manifest lists (here one removed by hand) is read
    back whole: the recording whose frames are gone is read again, never copied without frames."""
    root, data_dir = _ingested_in_parts_of_one_recording(tmp_path, egodex_sample, monkeypatch)
    parts = warehouse.read_manifest(data_dir, "egodex", 0)["hand_frames_parts"]
    lost = parts[0]
    (warehouse.shard_dir(data_dir, "hand_frames", "egodex", 0) / lost["file"]).unlink()
    _touch_hdf5(root, "part1/basic_pick_place/2")
    res = ingest.ingest_source(data_dir, "egodex", _roots(root))
    assert (res.recordings, res.reused) == (6, 4)  # the changed one and the one without its frames
    assert (res.parts_linked, res.parts_written) == (0, 6)  # nothing of an untrusted listing linked
    _assert_same_as_a_forced_full_read(data_dir, root, tmp_path)
