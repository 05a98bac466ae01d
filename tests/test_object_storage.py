"""Object storage for real: a moto S3 server on loopback (tests/s3_server.py).

Native datasets read from S3 one unit at a time agree with the same files read locally; the
warehouse on an S3 prefix is written, queried through the DuckDB catalog (httpfs) and served."""

from __future__ import annotations

from pathlib import Path

import numpy as np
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
