"""The real `openego` console script in subprocesses."""

import json
import os
import subprocess
import sys
from pathlib import Path

import duckdb
import yaml
from real_fixtures import real_fixture

OPENEGO = str(Path(sys.executable).parent / "openego")


def run(*args, check=True):
    env = os.environ | {"COLUMNS": "400", "NO_COLOR": "1"}  # rich must not wrap the error lines
    p = subprocess.run([OPENEGO, *args], capture_output=True, text=True, timeout=300, env=env)
    if check and p.returncode != 0:
        raise AssertionError(f"openego {' '.join(args)} failed ({p.returncode}):\n{p.stdout}\n{p.stderr}")
    return p


def test_ingest_the_real_release_sample_then_query_it(tmp_path):
    root = real_fixture("openego_release")
    data_dir = tmp_path / "wh"
    out = run(
        "ingest", "--source", "openego_release", "--root", str(root), "--data-dir", str(data_dir)
    ).stdout
    assert "hocap" in out
    con = duckdb.connect(str(data_dir / "openego.duckdb"), read_only=True)
    assert con.execute(
        "select count(*) from hand_frames where recording_id = 'hocap/demo_0000'"
    ).fetchone() == (676,)
    assert con.execute(
        "select bool_or(list_bool_or(right_visible::BOOLEAN[])) from hand_frames"
    ).fetchone() == (False,)
    assert con.execute("select task from recordings").fetchone()[0].startswith("Picking up")
    assert con.execute("select count(*) from primitives where origin = 'release'").fetchone() == (4,)
    con.close()
    # Re-ingesting the same root replaces, never duplicates; the config keeps the root once.
    run("ingest", "--source", "openego_release", "--root", str(root), "--data-dir", str(data_dir))
    cfg = yaml.safe_load((data_dir / "openego.yaml").read_text())
    assert len(cfg["sources"]["hocap"]) == 1
    q = run("sql", "--data-dir", str(data_dir), "select count(*) as n from hand_frames").stdout
    assert "676" in q
    # The runs are on the data dir's persistent Dagster instance, for the UI.
    assert (data_dir / "dagster_home" / "dagster.yaml").exists()


def test_samples_write_and_ingest_a_native_layout_source(tmp_path):
    run("samples", "write", "openego_release", str(tmp_path / "rel"), "--num-recordings", "1")
    demos = sorted((tmp_path / "rel").glob("*/demo_0000/annotation.json"))
    assert len(demos) == 5 and json.loads(demos[0].read_text())["actions"]
    episodes = sorted((tmp_path / "rel" / "EgoDex").rglob("*.hdf5"))  # EgoDex stays native in the release
    assert len(episodes) == 1
    data_dir = tmp_path / "wh"
    run(
        "ingest",
        "--source",
        "egodex",
        "--root",
        str(tmp_path / "rel" / "EgoDex"),
        "--data-dir",
        str(data_dir),
    )
    con = duckdb.connect(str(data_dir / "openego.duckdb"), read_only=True)
    (rid,) = con.execute("select recording_id from recordings").fetchone()
    assert rid.startswith("egodex/") and con.execute("select count(*) from hand_frames").fetchone()[0] > 0


def test_bad_arguments_give_clear_errors(tmp_path):
    p = run(
        "ingest", "--source", "nope", "--root", str(tmp_path), "--data-dir", str(tmp_path / "d"), check=False
    )
    assert p.returncode != 0 and "unknown reader" in p.stderr
    p = run(
        "ingest",
        "--source",
        "openego_release",
        "--root",
        str(tmp_path / "missing"),
        "--data-dir",
        str(tmp_path / "d"),
        check=False,
    )
    assert p.returncode != 0 and "does not exist" in p.stderr
