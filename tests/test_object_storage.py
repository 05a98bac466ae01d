"""Object storage for real: a moto S3 server on loopback (tests/s3_server.py).

Native datasets read from S3 one unit at a time agree with the same files read locally; the
warehouse on an S3 prefix is written, queried through the DuckDB catalog (httpfs) and served."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.fs as pafs
import pytest

from openego_assets import storage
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


def test_native_roots_on_s3_ingest_like_local_ones_one_recording_at_a_time(aws_env, tmp_path, monkeypatch):
    """The real HOT3D sequences and EgoDex samples read from S3 give the rows a local read gives;
    large files are streamed in only for the read of their recording; an unchanged shard is
    skipped without downloading; rows and quarantine entries name s3:// URLs."""
    from openego_assets import warehouse
    from openego_assets.ingest import ingest_source
    from openego_assets.samples.egodex import write_samples
    from openego_assets.sources import remote
    from schemas.records import SourceRoot

    egodex = tmp_path / "egodex_native"
    write_samples(egodex, seed=5, num_recordings=2, duration_s=2.0, render_video=True)
    natives = {"hot3d": real_fixture("hot3d"), "egodex": egodex}
    monkeypatch.setattr(remote, "SMALL_FILE_BYTES", 64 * 1024)  # so the samples have large files
    fetched: list[str] = []
    real_download = remote.RemoteRoot._download

    def counting(self, f, dest):
        fetched.append(f.rel)
        return real_download(self, f, dest)

    monkeypatch.setattr(remote.RemoteRoot, "_download", counting)
    for source, native in natives.items():
        uri = _upload(native, f"native/{source}")
        local_dir, remote_dir = tmp_path / f"local-{source}", tmp_path / f"remote-{source}"
        ingest_source(local_dir, source, [SourceRoot(reader=source, root=str(native))])
        fetched.clear()
        res = ingest_source(remote_dir, source, [SourceRoot(reader=source, root=uri)])
        assert res.recordings == 2 and not res.quarantined
        big = {f.rel for f in remote.RemoteRoot(uri, tmp_path).files().values() if f.size > 64 * 1024}
        assert big and big <= set(fetched)  # every large file streamed in (once for its recording)
        for table, key in (
            ("hand_frames", ["recording_id", "frame_index"]),
            ("primitives", ["primitive_id"]),
        ):
            a = warehouse.read_table(local_dir, table).sort_by([(k, "ascending") for k in key])
            b = warehouse.read_table(remote_dir, table).sort_by([(k, "ascending") for k in key])
            for col in a.column_names:  # NaN (no value) equals NaN here
                x, y = (json.dumps(t.column(col).to_pylist(), default=str) for t in (a, b))
                assert a.num_rows == b.num_rows and x == y, (table, col)
        recs = warehouse.read_table(remote_dir, "recordings").to_pylist()
        assert all(r["raw_uri"].startswith(uri + "/") for r in recs)
        if source == "egodex":
            assert all(r["video_uri"].startswith(uri + "/") and r["video_uri"].endswith(".mp4") for r in recs)
            # Decoders get a local copy of an s3:// video (fetched once, then reused).
            from training.data import resolve_uri

            copy = resolve_uri(recs[0]["video_uri"], remote_dir)
            assert copy.read_bytes() == (egodex / recs[0]["video_uri"][len(uri) + 1 :]).read_bytes()
            assert resolve_uri(recs[0]["video_uri"], remote_dir) == copy
        # Large files are placeholders again: the cache holds one recording at most, here none.
        cache = remote_dir / "cache" / "remote"
        assert (
            sum(p.stat().st_blocks for p in cache.rglob("*") if p.is_file() and p.stat().st_size > 64 * 1024)
            == 0
        )
        fetched.clear()
        again = ingest_source(remote_dir, source, [SourceRoot(reader=source, root=uri)])
        assert again.skipped == sorted(again.shards) and not fetched  # nothing downloaded


def test_a_bad_object_on_s3_is_quarantined_by_its_url(aws_env, tmp_path):
    from openego_assets.ingest import ingest_source
    from openego_assets.samples.egodex import write_samples
    from schemas.records import SourceRoot

    native = tmp_path / "egodex_native"
    write_samples(native, seed=6, num_recordings=2, duration_s=1.0, render_video=False)
    victim = sorted(native.rglob("*.hdf5"))[0]
    victim.write_bytes(b"not an hdf5 file")
    uri = _upload(native, "native/egodex-bad")
    res = ingest_source(
        tmp_path / "d", "egodex", [SourceRoot(reader="egodex", root=uri)], max_quarantine_fraction=1.0
    )
    assert res.recordings == 1 and len(res.quarantined) == 1
    assert res.quarantined[0].file == f"{uri}/{victim.relative_to(native).as_posix()}"


def test_an_s3_root_that_holds_nothing_fails_the_ingest_clearly(aws_env, tmp_path):
    from openego_assets.ingest import IngestError, ingest_source
    from schemas.records import SourceRoot

    with pytest.raises(IngestError, match="s3://openego-test/nothing-here.*cannot be listed"):
        ingest_source(tmp_path, "egodex", [SourceRoot(reader="egodex", root=f"s3://{BUCKET}/nothing-here")])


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


def test_a_publish_killed_before_its_pointer_changes_nothing_and_is_cleaned_up(
    aws_env, tmp_path, monkeypatch
):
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


def test_cli_ingests_an_s3_root_into_an_s3_warehouse_and_queries_it(aws_env, tmp_path):
    """The command line end to end: `openego ingest --root s3://...` with OPENEGO_WAREHOUSE_URI,
    then `openego sql` through the catalog (httpfs)."""
    import os
    import subprocess
    import sys

    uri = _upload(real_fixture("hot3d"), "native/hot3d-cli")
    env = {**os.environ, **aws_env.env, "OPENEGO_WAREHOUSE_URI": f"s3://{BUCKET}/cli-wh"}
    data_dir = tmp_path / "data"
    cli = [sys.executable, "-m", "orchestration.cli"]
    run = subprocess.run(
        [*cli, "ingest", "--source", "hot3d", "--root", uri, "--data-dir", str(data_dir)],
        env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert run.returncode == 0, run.stdout + run.stderr
    assert storage.warehouse_location(data_dir).uri == f"s3://{BUCKET}/cli-wh"
    q = subprocess.run(
        [*cli, "sql", "SELECT count(DISTINCT recording_id), min(raw_uri) FROM recordings", "--data-dir", str(data_dir)],
        env=env, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert q.returncode == 0, q.stderr
    assert "2" in q.stdout and f"{uri}/" in q.stdout.replace("\n", "").replace("│", "").replace(" ", "")
