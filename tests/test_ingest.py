"""The ingest pipeline: quarantine, one source's tables published together, re-ingest replaces, splits."""

import shutil

import numpy as np
import pyarrow.parquet as pq
import pytest

from openego_assets import ingest, warehouse
from openego_assets.sources.openego_release import OpenEgoReleaseReader
from schemas.records import PlatformConfig, SourceRoot


def _ingest_all(data_dir, source, roots):
    ingest.ingest_source(data_dir, source, roots, config=PlatformConfig())
    warehouse.refresh_catalog(data_dir)


def _source_state(data_dir, source):
    return {t: warehouse.read_table(data_dir, t, [source]) for t in ingest.SOURCE_TABLES}


def _source_bytes(data_dir, source):
    return {
        t: {
            str(p.relative_to(warehouse.table_dir(data_dir, t))): p.read_bytes()
            for p in warehouse.table_files(data_dir, t, source)
        }
        for t in ingest.SOURCE_TABLES
    }


@pytest.fixture()
def release_copy(release_sample, tmp_path):
    root, truth = release_sample
    dst = tmp_path / "release"
    shutil.copytree(root, dst)
    return dst, truth


def test_bad_files_are_quarantined_while_the_rest_ingests(release_copy, tmp_path):
    root, truth = release_copy
    demos = sorted((root / "HO-Cap").glob("demo_*"))
    (demos[0] / "annotation.json").write_text("{ truncated")
    data = (demos[1] / "joints.hdf5").read_bytes()
    (demos[1] / "joints.hdf5").write_bytes(data[: len(data) // 3])
    extra = root / "HO-Cap" / "demo_0099"
    shutil.copytree(sorted((root / "HOT3D").glob("demo_*"))[0], extra)
    import h5py

    with h5py.File(extra / "joints.hdf5", "a") as h:
        del h["left_hand"]
        h["left_hand"] = np.zeros((4, 21, 2), np.float32)
    data_dir = tmp_path / "wh"
    _ingest_all(data_dir, "hocap", [SourceRoot(reader="openego_release", root=str(root))])
    q = warehouse.read_table(data_dir, "quarantine", ["hocap"]).to_pylist()
    reasons = {r["recording_id"]: r for r in q}
    assert set(reasons) == {"hocap/demo_0000", "hocap/demo_0001", "hocap/demo_0099"}
    assert "JSON does not parse" in reasons["hocap/demo_0000"]["reason"]
    assert reasons["hocap/demo_0000"]["file"].endswith("annotation.json")
    assert "not a readable HDF5" in reasons["hocap/demo_0001"]["reason"]
    assert "shape" in reasons["hocap/demo_0099"]["reason"]
    # The other sources' demos under the same root are not hocap's business; hocap kept nothing bad.
    assert warehouse.read_table(data_dir, "recordings", ["hocap"]).num_rows == 0
    _ingest_all(data_dir, "hot3d", [SourceRoot(reader="openego_release", root=str(root))])
    assert warehouse.read_table(data_dir, "recordings", ["hot3d"]).num_rows == 2
    con = warehouse.connect(data_dir)
    assert con.execute("select count(*) from quarantine where source = 'hocap'").fetchall() == [(3,)]


def test_interrupted_ingest_leaves_the_previous_warehouse_intact(release_copy, tmp_path, monkeypatch):
    root, _ = release_copy
    data_dir = tmp_path / "wh"
    roots = [SourceRoot(reader="openego_release", root=str(root))]
    _ingest_all(data_dir, "egodex", roots)
    part = warehouse.partition_dir(data_dir, "hand_frames", "egodex")
    before = {str(p.relative_to(part)): p.read_bytes() for p in part.rglob("*.parquet")}
    state_before = _source_bytes(data_dir, "egodex")
    calls = {"n": 0}
    real_read = OpenEgoReleaseReader.read

    def dying_read(self, ref):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt  # the process is killed half way
        return real_read(self, ref)

    monkeypatch.setattr(OpenEgoReleaseReader, "read", dying_read)
    with pytest.raises(KeyboardInterrupt):
        ingest.ingest_source(data_dir, "egodex", roots, force=True)  # unchanged files: force a read
    assert {str(p.relative_to(part)): p.read_bytes() for p in part.rglob("*.parquet")} == before
    assert _source_bytes(data_dir, "egodex") == state_before
    leftovers = [p for p in (data_dir / "warehouse").iterdir() if p.name.startswith((".tmp", ".old"))]
    assert leftovers == []
    assert not (data_dir / "staging").exists()  # no side channel between assets


def test_a_publish_killed_half_way_is_completed_by_the_next_run(release_copy, tmp_path, monkeypatch):
    """SIGKILL between the renames of one source's tables: the journal written before them lets
    the next catalog refresh (or ingest) finish the publish, so the source is wholly new."""
    import os

    root, _ = release_copy
    data_dir = tmp_path / "wh"
    roots = [SourceRoot(reader="openego_release", root=str(root))]
    _ingest_all(data_dir, "hocap", roots)
    old = _source_state(data_dir, "hocap")
    shutil.rmtree(sorted((root / "HO-Cap").glob("demo_*"))[0])  # the new state has one recording less
    real_rename, calls = os.rename, {"n": 0}

    def dying_rename(a, b):
        calls["n"] += 1
        if calls["n"] == 4:  # after recordings and half of hand_frames moved
            raise SystemExit("killed")
        real_rename(a, b)

    monkeypatch.setattr(warehouse.os, "rename", dying_rename)
    with pytest.raises(SystemExit):
        ingest.ingest_source(data_dir, "hocap", roots)
    monkeypatch.setattr(warehouse.os, "rename", real_rename)
    assert list((data_dir / "warehouse").glob(".publish-hocap-000.json"))  # the journal survived the crash
    warehouse.refresh_catalog(data_dir)  # recovers first
    new = _source_state(data_dir, "hocap")
    assert new["recordings"].num_rows == old["recordings"].num_rows - 1
    rids = set(new["recordings"]["recording_id"].to_pylist())
    for t in ("hand_frames", "primitives", "splits"):
        assert set(new[t]["recording_id"].to_pylist()) <= rids, t  # no orphans in any table
    assert not list((data_dir / "warehouse").glob(".publish-*"))
    assert not [p for p in (data_dir / "warehouse").iterdir() if p.name.startswith((".tmp", ".old"))]


def test_reingest_replaces_rows_never_duplicates(release_copy, tmp_path):
    root, truth = release_copy
    data_dir = tmp_path / "wh"
    roots = [SourceRoot(reader="openego_release", root=str(root))]
    _ingest_all(data_dir, "hoi4d", roots)
    _ingest_all(data_dir, "hoi4d", roots)
    con = warehouse.connect(data_dir)
    n_frames = sum(t.recording.num_frames for t in truth.values() if t.recording.source == "hoi4d")
    assert con.execute("select count(*) from hand_frames where source = 'hoi4d'").fetchall() == [(n_frames,)]
    assert con.execute("select count(*), count(distinct recording_id) from recordings").fetchall() == [(2, 2)]
    assert con.execute("select count(*) from primitives").fetchall()[0][0] == sum(
        len(t.primitives) for t in truth.values() if t.recording.source == "hoi4d"
    )


def test_hand_frames_sorted_with_row_group_statistics(release_copy, tmp_path):
    root, truth = release_copy
    data_dir = tmp_path / "wh"
    _ingest_all(data_dir, "holoassist", [SourceRoot(reader="openego_release", root=str(root))])
    files = warehouse.table_files(data_dir, "hand_frames", "holoassist")
    t = pq.read_table(files[0])
    keys = list(zip(t.column("recording_id").to_pylist(), t.column("frame_index").to_pylist(), strict=True))
    assert keys == sorted(keys)
    md = pq.ParquetFile(files[0]).metadata
    stats = md.row_group(0).column(0).statistics
    assert stats is not None and stats.has_min_max


def test_one_read_pass_publishes_every_table_of_the_source(release_copy, tmp_path):
    root, truth = release_copy
    data_dir = tmp_path / "wh"
    res = ingest.ingest_source(data_dir, "holoassist", [SourceRoot(reader="openego_release", root=str(root))])
    assert set(res.published) == set(ingest.SOURCE_TABLES)
    n = sum(t.recording.num_frames for t in truth.values() if t.recording.source == "holoassist")
    assert res.published["hand_frames"] == n == res.frames
    assert res.published["recordings"] == res.recordings == 2
    assert res.published["splits"] == 2 and res.published["license_manifest"] == 1
    out = warehouse.read_table(data_dir, "hand_frames", ["holoassist"])
    keys = list(zip(out["recording_id"].to_pylist(), out["frame_index"].to_pylist(), strict=True))
    assert keys == sorted(keys)


def test_splits_are_deterministic_disjoint_and_about_ten_percent():
    import pyarrow as pa

    ids = [f"egodex/task/{i}" for i in range(5000)]
    subjects = [f"s{i % 50}" for i in range(5000)]
    recs = pa.table({"recording_id": ids, "source": ["egodex"] * 5000, "subject": subjects})
    a = ingest.compute_splits(recs, PlatformConfig())
    b = ingest.compute_splits(recs, PlatformConfig())
    assert a.equals(b)
    held = a.column("split").to_pylist().count("heldout") / 5000
    assert 0.08 < held < 0.12
    other_seed = ingest.compute_splits(recs, PlatformConfig(split_seed=1))
    assert not other_seed.equals(a)
    by_subject = ingest.compute_splits(recs, PlatformConfig(split_by="subject")).to_pylist()
    per_subject = {}
    for r, s in zip(by_subject, subjects, strict=True):
        per_subject.setdefault(s, set()).add(r["split"])
    assert all(len(v) == 1 for v in per_subject.values())  # a subject never straddles the split


def test_catalog_answers_from_any_working_directory(release_copy, tmp_path, monkeypatch):
    import duckdb

    root, _ = release_copy
    data_dir = tmp_path / "wh"
    _ingest_all(data_dir, "hot3d", [SourceRoot(reader="openego_release", root=str(root))])
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    con = duckdb.connect(str(data_dir / "openego.duckdb"), read_only=True)
    (typ,) = con.execute("select typeof(left_joints) from hand_frames limit 1").fetchone()
    assert typ == "FLOAT[3][21]"
    assert con.execute("select count(*) from recordings").fetchone()[0] == 2
    assert con.execute("select count(*) from evaluation_metrics").fetchone()[0] == 0  # empty but defined
    assert con.execute("select count(*) from license_manifest where source='hot3d'").fetchone()[0] == 1


def test_derived_primitive_only_for_recordings_without_language():
    from openego_assets.samples.motion import generate_recording

    t = generate_recording("hocap", "x", seed=3, duration_s=4.0, occlusions=False)
    assert ingest.derived_primitives(t) == []  # it has primitives of its own
    t.primitives = []
    (p,) = ingest.derived_primitives(t)
    assert (p.origin, p.label, p.t_start) == ("derived", t.recording.task, 0.0)
    assert p.actor in ("left_hand", "right_hand", "both_hands")  # inferred from which hands move
    t.recording = t.recording.model_copy(update={"task": "task_1"})
    assert ingest.derived_primitives(t) == []  # a bare id is no language
