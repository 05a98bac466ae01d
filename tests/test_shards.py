"""Source x shard ingest: stable shards, recorded counts, incremental skips, per-shard publish."""

import json
import os
import shutil

import pyarrow as pa
import pytest

from openego_assets import ingest, shards, warehouse
from openego_assets.sources.egodex import EgoDexReader
from schemas.records import PlatformConfig, SourceRoot


@pytest.fixture()
def egodex_root(egodex_sample, tmp_path):
    root = tmp_path / "root"
    shutil.copytree(egodex_sample, root)
    return root


def _roots(root):
    return [SourceRoot(reader="egodex", root=str(root))]


def _file_state(data_dir):
    """(inode, mtime_ns) of every part file and manifest, by path: what a publish replaced."""
    base = warehouse.warehouse_dir(data_dir)
    return {
        str(p.relative_to(base)): (p.stat().st_ino, p.stat().st_mtime_ns)
        for p in base.rglob("*")
        if p.is_file() and (p.suffix == ".parquet" or p.name == "manifest.json") and "_empty" not in p.parts
    }


def _shard_files(state, source, shard):
    name = f"source={source}/{warehouse.shard_name(shard)}/"
    return {k: v for k, v in state.items() if name in k}


def test_a_recordings_shard_is_a_fixed_hash_of_its_id():
    # Literals: a change of hash function or of its input would move every recording.
    assert shards.shard_of("egodex/basic_pick_place/0", 128) == 103
    assert shards.shard_of("hot3d/P0001_10a27bf7", 4) == 3
    assert shards.recording_shard("egodex/part1/add_remove_lid/0") == 28
    assert shards.partition_key("egodex", 17) == "egodex-017"
    assert shards.parse_partition_key("egodex-017") == ("egodex", 17)
    with pytest.raises(ValueError, match="not a shard partition key"):
        shards.parse_partition_key("egodex-128")
    keys = shards.partition_keys()
    assert len(keys) == len(set(keys)) == sum(shards.SHARD_COUNTS.values()) < 1000


def test_rows_land_in_their_recordings_shard_folder(egodex_root, tmp_path):
    data_dir = tmp_path / "wh"
    res = ingest.ingest_source(data_dir, "egodex", _roots(egodex_root))
    assert res.recordings == 6 and set(res.shards.values()) == {"read"} and len(res.shards) == 128
    for table in ("recordings", "hand_frames", "primitives", "splits"):
        files = warehouse.table_files(data_dir, table, "egodex")
        assert files, table
        for f in files:
            shard = int(f.parent.name.split("=")[1])
            ids = set(pa.parquet.read_table(f, columns=["recording_id"])["recording_id"].to_pylist())
            assert {shards.recording_shard(r) for r in ids} == {shard}, (table, f)
    # Shards without recordings hold no files at all (122 of EgoDex's 128 here).
    assert len({f.parent for f in warehouse.table_files(data_dir, "hand_frames", "egodex")}) == 6
    assert warehouse.recorded_shard_counts(data_dir) == {"egodex": 128}
    warehouse.refresh_catalog(data_dir)
    con = warehouse.connect(data_dir)
    try:
        cols = [d[0] for d in con.execute("select * from hand_frames limit 0").description]
        assert "shard" not in cols and "source" in cols  # the views keep their columns
        assert con.execute("select count(distinct recording_id) from hand_frames").fetchone() == (6,)
    finally:
        con.close()


def test_a_changed_shard_count_fails_loudly_saying_how_to_reshard(egodex_root, tmp_path, monkeypatch):
    data_dir = tmp_path / "wh"
    ingest.ingest_source(data_dir, "egodex", _roots(egodex_root))
    monkeypatch.setitem(shards.SHARD_COUNTS, "egodex", 64)
    with pytest.raises(ingest.IngestError, match=r"ingested into 128 shards.*splits it into 64.*re-shard"):
        ingest.ingest_source(data_dir, "egodex", _roots(egodex_root))
    assert json.loads(warehouse.shards_record_path(data_dir).read_text()) == {"egodex": 128}


def test_an_unchanged_shard_is_skipped_without_a_read(egodex_root, tmp_path, monkeypatch):
    data_dir = tmp_path / "wh"
    ingest.ingest_source(data_dir, "egodex", _roots(egodex_root))
    before = _file_state(data_dir)

    def read(self, ref):
        raise AssertionError(f"{ref.recording_id} was read although nothing changed")

    monkeypatch.setattr(EgoDexReader, "read", read)
    res = ingest.ingest_source(data_dir, "egodex", _roots(egodex_root))
    assert res.skipped == list(range(128)) and res.recordings == 0
    assert _file_state(data_dir) == before  # nothing rewritten either


def test_one_changed_file_rereads_its_shard_only(egodex_root, tmp_path, egodex_reads):
    data_dir = tmp_path / "wh"
    ingest.ingest_source(data_dir, "egodex", _roots(egodex_root))
    before = _file_state(data_dir)
    egodex_reads.clear()
    ann = egodex_root / "annotations" / "test" / "basic_pick_place" / "0.json"
    text = ann.read_text()
    st = ann.stat()
    ann.write_text(text.replace('"', "'", 0) + " ")  # new content; the hash sees it
    os.utime(ann, ns=(st.st_atime_ns, st.st_mtime_ns))  # even with the old mtime
    changed = shards.recording_shard("egodex/test/basic_pick_place/0")
    res = ingest.ingest_source(data_dir, "egodex", _roots(egodex_root))
    assert egodex_reads == ["egodex/test/basic_pick_place/0"]
    assert [k for k, v in res.shards.items() if v == "read"] == [changed]
    after = _file_state(data_dir)
    others_before = {k: v for k, v in before.items() if k not in _shard_files(before, "egodex", changed)}
    others_after = {k: v for k, v in after.items() if k not in _shard_files(after, "egodex", changed)}
    assert others_after == others_before  # same inodes and mtimes: other shards untouched
    assert _shard_files(after, "egodex", changed) != _shard_files(before, "egodex", changed)


def test_a_removed_recording_disappears_from_its_shard_only(egodex_root, tmp_path, egodex_reads):
    data_dir = tmp_path / "wh"
    ingest.ingest_source(data_dir, "egodex", _roots(egodex_root))
    before = _file_state(data_dir)
    gone = "egodex/part1/basic_pick_place/2"
    (egodex_root / "part1" / "basic_pick_place" / "2.hdf5").unlink()
    egodex_reads.clear()
    res = ingest.ingest_source(data_dir, "egodex", _roots(egodex_root))
    shard = shards.recording_shard(gone)
    assert [k for k, v in res.shards.items() if v == "read"] == [shard] and egodex_reads == []
    recs = warehouse.read_table(data_dir, "recordings", ["egodex"])["recording_id"].to_pylist()
    assert gone not in recs and len(recs) == 5
    frames = warehouse.read_table(data_dir, "hand_frames", ["egodex"])["recording_id"].to_pylist()
    assert gone not in set(frames)
    assert _shard_files(_file_state(data_dir), "egodex", shard).keys() == {
        f"_manifests/source=egodex/{warehouse.shard_name(shard)}/manifest.json"
    }  # the emptied shard keeps only its manifest
    after = _file_state(data_dir)
    assert {k: v for k, v in after.items() if f"shard={shard:03d}" not in k} == {
        k: v for k, v in before.items() if f"shard={shard:03d}" not in k
    }


def test_quarantine_rows_belong_to_the_shard(egodex_root, tmp_path):
    data_dir = tmp_path / "wh"
    bad = egodex_root / "part1" / "add_remove_lid" / "0.hdf5"
    bad.write_bytes(bad.read_bytes()[:100])
    ingest.ingest_source(data_dir, "egodex", _roots(egodex_root))
    shard = shards.recording_shard("egodex/part1/add_remove_lid/0")
    q = warehouse.read_table(data_dir, "quarantine", ["egodex"], shard=shard).to_pylist()
    assert [r["recording_id"] for r in q] == ["egodex/part1/add_remove_lid/0"]
    assert warehouse.read_table(data_dir, "quarantine", ["egodex"]).num_rows == 1
    assert warehouse.read_manifest(data_dir, "egodex", shard)["quarantined"] == 1


def test_a_shard_publish_killed_half_way_is_completed_and_touches_no_other_shard(
    egodex_root, tmp_path, monkeypatch
):
    data_dir = tmp_path / "wh"
    ingest.ingest_source(data_dir, "egodex", _roots(egodex_root))
    before = _file_state(data_dir)
    rid = "egodex/part1/basic_pick_place/5"
    shard = shards.recording_shard(rid)
    (egodex_root / "part1" / "basic_pick_place" / "5.mp4").unlink()  # the shard's files changed
    real_rename, calls = os.rename, {"n": 0}

    def dying_rename(a, b):
        calls["n"] += 1
        if calls["n"] == 3:  # recordings swapped in, hand_frames not yet
            raise SystemExit("killed")
        real_rename(a, b)

    monkeypatch.setattr(warehouse.os, "rename", dying_rename)
    with pytest.raises(SystemExit):
        ingest.ingest_source(data_dir, "egodex", _roots(egodex_root), shards_wanted=[shard])
    monkeypatch.setattr(warehouse.os, "rename", real_rename)
    journal = warehouse.warehouse_dir(data_dir) / f".publish-egodex-{shard:03d}.json"
    assert journal.exists()
    assert warehouse.recover(data_dir, "egodex") == [f"egodex-{shard:03d}"]
    assert not journal.exists()
    after = _file_state(data_dir)
    assert {k: v for k, v in after.items() if f"shard={shard:03d}" not in k} == {
        k: v for k, v in before.items() if f"shard={shard:03d}" not in k
    }
    recs = warehouse.read_table(data_dir, "recordings", ["egodex"], shard=shard).to_pylist()
    assert [r["recording_id"] for r in recs] == [rid] and recs[0]["video_uri"] is None  # wholly new
    leftovers = [
        p for p in warehouse.warehouse_dir(data_dir).rglob(".*") if p.name.startswith((".tmp", ".old"))
    ]
    assert leftovers == []


def test_splits_of_an_unchanged_shard_are_not_read_again(egodex_root, tmp_path, monkeypatch):
    data_dir = tmp_path / "wh"
    cfg = PlatformConfig()
    ingest.ingest_source(data_dir, "egodex", _roots(egodex_root), config=cfg)
    shard = shards.recording_shard("egodex/test/basic_pick_place/4")
    reads: list[tuple] = []
    real = warehouse.read_table

    def read_table(data_dir, table, sources=None, *, shard=None):
        reads.append((table, tuple(sources or ()), shard))
        return real(data_dir, table, sources, shard=shard)

    monkeypatch.setattr(warehouse, "read_table", read_table)
    assert all(ingest.write_splits(data_dir, "egodex", cfg, k) is None for k in range(128))
    assert reads == []  # up to date: no table read at all
    new_cfg = cfg.model_copy(update={"split_seed": 7, "heldout_fraction": 1.0})
    t = ingest.write_splits(data_dir, "egodex", new_cfg, shard)
    assert reads == [("recordings", ("egodex",), shard)]  # only that shard's recordings
    assert t is not None and t["split"].to_pylist() == ["heldout"]
    assert ingest.write_splits(data_dir, "egodex", new_cfg, shard) is None  # and now it is current


def test_a_sources_backfill_is_cut_into_range_runs():
    from orchestration.assets.ingestion import ingest_source
    from orchestration.runner import shard_runs

    assert ingest_source.backfill_policy.max_partitions_per_run == 32
    runs = shard_runs("egodex")
    assert [len(r) for r in runs] == [32] * 4 and runs[0][0] == "egodex-000" and runs[-1][-1] == "egodex-127"
    assert [len(r) for r in shard_runs("egodex", workers=8)] == [16] * 8
    assert shard_runs("hot3d", workers=2) == [["hot3d-000", "hot3d-001"], ["hot3d-002", "hot3d-003"]]
    # Only contiguous keys share a run (a run is a key range).
    assert shard_runs("egodex", [1, 2, 3, 50]) == [["egodex-001", "egodex-002", "egodex-003"], ["egodex-050"]]
    assert shard_runs("hocap", []) == []


@pytest.mark.parametrize("listing", ["parts", "no parts"])
def test_the_ingest_assets_frame_checks_agree_with_the_whole_reading_no_frames_or_one_shard_at_a_time(
    egodex_root, tmp_path, monkeypatch, listing
):
    """The hand-frame checks and metadata of a run are combined from the statistics each shard's
    manifest keeps per part file (no frames read back; here a part per recording, 2 shards); a manifest written before parts were listed makes them read the shard,
    one at a time (a backfill run holds up to 32 shards). Both give the answers of the checks run
    over all the frames at once."""
    import json

    import numpy as np

    from openego_assets import quality
    from orchestration.assets import ingestion
    from orchestration.partitions import partition_key

    monkeypatch.setattr(ingest, "PART_RECORDINGS", 1)  # a part per recording
    monkeypatch.setitem(shards.SHARD_COUNTS, "egodex", 2)  # several recordings a shard
    data_dir = tmp_path / "wh"
    ingest.ingest_source(data_dir, "egodex", _roots(egodex_root))
    keys = sorted({partition_key("egodex", int(f.parent.name.split("=")[1]))
                   for f in warehouse.table_files(data_dir, "hand_frames", "egodex")})  # fmt: skip
    assert len(keys) == 2
    shard_ids = [int(k.rsplit("-", 1)[1]) for k in keys]
    listed = [warehouse.read_manifest(data_dir, "egodex", k)["hand_frames_parts"] for k in shard_ids]
    assert max(len(p) for p in listed) > 1  # some shard has several parts
    if listing == "no parts":
        for k in shard_ids:
            path = warehouse.manifest_path(data_dir, "egodex", k)
            m = json.loads(path.read_text())
            del m["hand_frames_parts"]
            path.write_text(json.dumps(m))
    sizes: list[int] = []
    real_read = warehouse.read_table

    def one_shard(d, table, sources=None, *, shard=None):
        assert table != "hand_frames" or shard is not None  # never the whole run's frames at once
        t = real_read(d, table, sources, shard=shard)
        sizes.append(t.num_rows)
        return t

    monkeypatch.setattr(warehouse, "read_table", one_shard)
    meta, checks, _ = ingestion._frames_checks(data_dir, keys)
    monkeypatch.setattr(warehouse, "read_table", real_read)
    whole = warehouse.read_table(data_dir, "hand_frames", ["egodex"])
    if listing == "parts":
        assert sizes == []
    else:
        assert len(sizes) == 2 and max(sizes) < whole.num_rows
    assert meta["frames"] == whole.num_rows
    assert meta["recordings"] == len(set(whole.column("recording_id").to_pylist()))
    f = warehouse.hand_frames_from_arrow(whole)
    assert np.isclose(meta["left_visible_fraction"], f.left_visible.mean())
    assert np.isclose(meta["frames_with_a_hand"], (f.left_visible.any(1) | f.right_visible.any(1)).mean())
    wrist = f.right_joints[:, 0][f.right_visible[:, 0]].astype(np.float64).mean(0)
    assert meta["right_wrist_mean_m"].value == [round(float(x), 4) for x in wrist]
    assert checks["finite"].metadata == quality.check_visible_joints_finite(whole).metadata
    assert checks["in_front"].metadata == pytest.approx(quality.check_visible_in_front(whole).metadata)
    want = quality.check_bone_lengths_stable(whole, "egodex")
    assert (checks["bones"].passed, checks["bones"].metadata["worst_cv"]) == (
        want.passed, pytest.approx(want.metadata["worst_cv"])
    )  # fmt: skip
    assert checks["bones"].metadata["worst_recording"] == want.metadata["worst_recording"]
