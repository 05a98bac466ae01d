"""Object storage for real: a moto S3 server on loopback (tests/s3_server.py).

Native datasets read from S3 one unit at a time agree with the same files read locally; the
warehouse on an S3 prefix is written, queried through the DuckDB catalog (httpfs) and served."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow.fs as pafs
import pytest

from openego_assets import storage
from openego_assets.sources import get_reader
from openego_assets.sources.remote import RemoteLayout, RemoteRoot, unit_of
from tests.real_fixtures import real_fixture
from tests.s3_server import S3Server

BUCKET = "openego-test"


@pytest.fixture(scope="module")
def s3(tmp_path_factory):
    with S3Server(tmp_path_factory.mktemp("moto")) as server:
        server.create_bucket(BUCKET)
        yield server


@pytest.fixture()
def aws_env(s3, monkeypatch):
    for k, v in s3.env.items():
        monkeypatch.setenv(k, v)
    return s3


def _upload(local: Path, prefix: str) -> str:
    fs = storage.s3_filesystem()
    for f in sorted(p for p in local.rglob("*") if p.is_file()):
        with fs.open_output_stream(f"{BUCKET}/{prefix}/{f.relative_to(local).as_posix()}") as out:
            out.write(f.read_bytes())
    return f"s3://{BUCKET}/{prefix}"


def test_unit_of_groups_recordings_and_shared_files():
    assert unit_of("P0003_c701bd11/mps/slam/x.csv", 1) == "P0003_c701bd11"
    assert unit_of("object_library/instance.json", 1, ("object_library",)) is None
    assert unit_of("README.md", 1) is None
    assert unit_of("assemble/12.hdf5", "stem") == "assemble/12"
    assert unit_of("assemble/12.mp4", "stem") == "assemble/12"
    assert unit_of("annotations/assemble/12.json", "stem") is None


def test_hot3d_read_from_s3_matches_local_and_stages_one_unit(aws_env, tmp_path):
    local = real_fixture("hot3d")
    uri = _upload(local, "native/hot3d")
    remote = RemoteRoot(uri + "/", tmp_path / "scratch", RemoteLayout(1, shared=("object_library",)))
    assert sorted(remote.units()) == ["P0002_273c2819", "P0003_c701bd11"]
    reader = get_reader("hot3d")
    local_reads = {ref.native_id: reader.read(ref) for ref in reader.discover(local)}
    seen = {}
    for unit in remote.units():
        with remote.staged(unit) as root:
            staged = sorted(p.relative_to(root).parts[0] for p in root.iterdir())
            # the unit and the shared folder only: never the other sequence
            assert staged == sorted([unit, "README.md", "object_library"])
            for ref in reader.discover(root):
                seen[ref.native_id] = reader.read(ref)
                assert remote.to_url(ref.path).startswith(uri + "/" + unit)
        assert not (tmp_path / "scratch" / unit).exists()  # deleted before the next unit
    assert sorted(seen) == sorted(local_reads)
    for nid, data in seen.items():
        ref_data = local_reads[nid]
        np.testing.assert_array_equal(data.frames.left_joints, ref_data.frames.left_joints)
        np.testing.assert_array_equal(data.frames.right_visible, ref_data.frames.right_visible)


def test_a_missing_root_is_a_clear_error(aws_env, tmp_path):
    from openego_assets.errors import ReaderError

    with pytest.raises(ReaderError, match="s3://openego-test/nothing-here"):
        RemoteRoot(f"s3://{BUCKET}/nothing-here", tmp_path).files()


def test_duckdb_reads_s3_parquet_through_httpfs(aws_env):
    import duckdb
    import pyarrow as pa
    import pyarrow.parquet as pq

    pq.write_table(
        pa.table({"a": [1, 2, 3]}), f"{BUCKET}/t/part-0.parquet", filesystem=storage.s3_filesystem()
    )
    con = duckdb.connect()
    storage.duckdb_s3_setup(con)
    assert con.execute(f"SELECT sum(a) FROM read_parquet('s3://{BUCKET}/t/*.parquet')").fetchone() == (6,)
    # the secret is temporary: nothing about it is persisted
    assert con.execute("SELECT persistent FROM duckdb_secrets() WHERE name = 'openego_s3'").fetchone() == (
        False,
    )


def test_binding_a_data_dir_is_explicit_and_never_silent(tmp_path):
    assert storage.warehouse_location(tmp_path) is None
    loc = storage.bind_warehouse(tmp_path, f"s3://{BUCKET}/wh")
    assert loc and loc.uri == f"s3://{BUCKET}/wh"
    assert storage.bind_warehouse(tmp_path, f"s3://{BUCKET}/wh/") == loc  # same place
    with pytest.raises(storage.StorageError, match="binds this data dir"):
        storage.bind_warehouse(tmp_path, f"s3://{BUCKET}/elsewhere")
    with pytest.raises(storage.StorageError, match="binds this data dir"):
        storage.bind_warehouse(tmp_path, None)
    with pytest.raises(storage.StorageError, match="not an s3://"):
        storage.parse_s3_uri("http://x/y")


def _hot3d_roots():
    from schemas.records import SourceRoot

    return [SourceRoot(reader="hot3d", root=str(real_fixture("hot3d")))]


def test_warehouse_on_s3_ingest_query_serve(aws_env, tmp_path):
    """Ingest the real HOT3D sequences into an S3 warehouse, query them through the catalog
    (DuckDB httpfs), serve a clip's joints over HTTP; nothing of the warehouse stays local."""
    import httpx
    from live_server import LiveServer

    from api.keys import KeyStore
    from api.main import create_app
    from api.settings import ApiSettings
    from openego_assets import warehouse
    from openego_assets.ingest import ingest_source
    from openego_assets.licenses import LICENSES
    from schemas.records import SourceRoot

    data_dir = tmp_path / "data"
    storage.bind_warehouse(data_dir, f"s3://{BUCKET}/wh1")
    result = ingest_source(data_dir, "hot3d", _hot3d_roots())
    assert result.recordings == 2 and not result.quarantined
    # The Parquet is on S3 (and only there); pointers name it; no local part file exists.
    fs = storage.s3_filesystem()
    keys = [i.path for i in fs.get_file_info(pafs.FileSelector(f"{BUCKET}/wh1", recursive=True))]
    assert any("/hand_frames/source=hot3d/shard=" in k and k.endswith(".parquet") for k in keys)
    assert any("/_current/hot3d-" in k for k in keys)
    assert not list((data_dir / "warehouse").glob("hand_frames/**/*.parquet"))

    local = tmp_path / "local"
    ingest_source(local, "hot3d", _hot3d_roots())
    warehouse.refresh_catalog(data_dir)
    warehouse.refresh_catalog(local)
    q = "SELECT recording_id, count(*), sum(left_visible[1]::INT) FROM hand_frames GROUP BY 1 ORDER BY 1"
    con = warehouse.connect(data_dir)
    remote_rows = con.execute(q).fetchall()
    con.close()
    con = warehouse.connect(local)
    assert remote_rows == con.execute(q).fetchall() and len(remote_rows) == 2
    con.close()

    # Re-ingest with nothing changed: every shard skipped, its manifest read back from S3.
    again = ingest_source(data_dir, "hot3d", _hot3d_roots())
    assert again.skipped == sorted(again.shards) and again.shards

    # A source with language primitives (clips) too: EgoDex samples, on S3 and locally.
    from openego_assets.samples.egodex import write_samples

    native = tmp_path / "egodex"
    write_samples(native, seed=3, num_recordings=2, duration_s=2.0, render_video=False)
    egodex_roots = [SourceRoot(reader="egodex", root=str(native))]
    assert ingest_source(data_dir, "egodex", egodex_roots).recordings == 2
    ingest_source(local, "egodex", egodex_roots)

    key = KeyStore.for_data_dir(data_dir).create("s3", ["egodex"], LICENSES)[0]
    app = create_app(ApiSettings(data_dir=data_dir, rate_per_s=0))
    with LiveServer(app) as srv:
        h = {"X-API-Key": key}
        clips = httpx.get(f"{srv.url}/v1/clips", params={"source": "egodex"}, headers=h, timeout=30).json()
        assert clips["items"], clips
        clip = clips["items"][0]
        joints = httpx.get(f"{srv.url}/v1/clips/{clip['clip_id']}/joints", headers=h, timeout=30)
        assert joints.status_code == 200, joints.text
        frames = joints.json()["frames"]
    want = warehouse.read_table(local, "hand_frames").to_pandas()
    want = want[want.recording_id == clip["recording_id"]].set_index("frame_index")
    assert len(frames) > 10
    for fr in (frames[0], frames[len(frames) // 2]):
        row = want.loc[fr["frame_index"]]
        for hand in ("left", "right"):
            got = np.array([[np.nan if v is None else v for v in j] for j in fr[f"{hand}_joints"]])
            np.testing.assert_allclose(got, np.stack(row[f"{hand}_joints"]).astype(float), atol=1e-6)
            assert fr[f"{hand}_visible"] == list(row[f"{hand}_visible"])


def test_a_publish_killed_before_its_pointer_changes_nothing_and_is_cleaned_up(aws_env, tmp_path, monkeypatch):
    import pyarrow as pa

    from openego_assets import remote_warehouse, warehouse
    from schemas.tables import TABLES

    data_dir = tmp_path / "d"
    storage.bind_warehouse(data_dir, f"s3://{BUCKET}/crash")

    def publish_licenses(note: str) -> None:
        w = warehouse.PartitionWriter(data_dir, "license_manifest", "hocap")
        row = {n: None for n in TABLES["license_manifest"].names}
        row.update(source="hocap", license_id="x", license_url="u", attribution="a", notes=note)
        row.update(commercial_use=False, derivatives_allowed=False, redistribution="none")
        w.write(pa.Table.from_pylist([row], schema=TABLES["license_manifest"]))
        warehouse.publish(data_dir, "hocap", [w])

    publish_licenses("v1")
    real_put = remote_warehouse.put_json

    def killed(loc, rel, obj, fs=None):
        if rel.startswith(remote_warehouse.CURRENT):
            raise KeyboardInterrupt("killed before the pointer")
        return real_put(loc, rel, obj, fs)

    monkeypatch.setattr(remote_warehouse, "put_json", killed)
    with pytest.raises(KeyboardInterrupt):
        publish_licenses("v2")
    monkeypatch.setattr(remote_warehouse, "put_json", real_put)
    assert warehouse.read_table(data_dir, "license_manifest").column("notes").to_pylist() == ["v1"]
    folder = f"{BUCKET}/crash/license_manifest/source=hocap"
    fs = storage.s3_filesystem()

    def objects() -> int:
        return len(fs.get_file_info(pafs.FileSelector(folder, recursive=True)))

    assert objects() == 2  # v1 and the orphaned upload of v2
    publish_licenses("v3")
    publish_licenses("v4")
    assert warehouse.read_table(data_dir, "license_manifest").column("notes").to_pylist() == ["v4"]
    assert objects() == 2  # v4 and v3 (kept one publish for readers of the old catalog); orphan gone
