"""Real Dagster materializations of the ingestion assets, their checks, and the code location."""

import numpy as np
import pyarrow.parquet as pq
from dagster import AssetKey, materialize

from openego_assets import warehouse
from orchestration.assets.ingestion import INGESTION_ASSETS
from orchestration.resources import OpenEgoResource, save_platform_config
from schemas.records import PlatformConfig, SourceRoot
from schemas.sources import SOURCE_IDS


def _config(tmp_path, root):
    data_dir = tmp_path / "wh"
    cfg = PlatformConfig(
        data_dir=str(data_dir),
        sources={s: [SourceRoot(reader="openego_release", root=str(root))] for s in SOURCE_IDS},
    )
    path = save_platform_config(cfg, tmp_path / "openego.yaml")
    return data_dir, OpenEgoResource(config_path=str(path))


def test_definitions_load_with_the_asset_keys_and_checks():
    from orchestration.definitions import defs

    graph = defs.resolve_asset_graph()
    keys = {k.to_user_string() for k in graph.get_all_asset_keys()}
    assert {"raw_recordings", "hand_frames", "primitives", "license_manifest", "splits"} <= keys
    checks = {(c.asset_key.to_user_string(), c.name) for c in graph.asset_check_keys}
    assert ("hand_frames", "bone_lengths_stable") in checks
    assert ("splits", "splits_disjoint") in checks
    assert ("license_manifest", "every_source_licensed") in checks
    assert ("primitives", "primitives_inside_recording") in checks
    for key in ("raw_recordings", "hand_frames", "primitives", "license_manifest", "splits"):
        assert (
            graph.get(next(k for k in graph.get_all_asset_keys() if k.to_user_string() == key)).partitions_def
            is not None
        )


def test_materialize_every_source_partition_and_all_checks_pass(release_sample, tmp_path, dagster_instance):
    root, truth = release_sample
    data_dir, resource = _config(tmp_path, root)
    for source in SOURCE_IDS:
        result = materialize(
            INGESTION_ASSETS, partition_key=source, resources={"openego": resource}, instance=dagster_instance
        )
        assert result.success
        evals = result.get_asset_check_evaluations()
        assert len(evals) == 8
        assert all(e.passed for e in evals), [(e.check_name, e.description) for e in evals if not e.passed]
    con = warehouse.connect(data_dir)
    assert con.execute("select count(distinct source) from recordings").fetchone()[0] == 6
    assert con.execute("select count(*) from hand_frames").fetchone()[0] == sum(
        t.recording.num_frames for t in truth.values()
    )
    assert con.execute("select count(*) from license_manifest").fetchone()[0] == 6
    mats = dagster_instance.fetch_materializations(AssetKey("hand_frames"), limit=10).records
    assert {m.partition_key for m in mats} == set(SOURCE_IDS)


def test_bone_length_check_fails_on_a_corrupted_partition(release_sample, tmp_path, dagster_instance):
    """A check that can fail: stretch one finger bone in half the frames of the staged data."""
    from openego_assets import ingest
    from orchestration.assets.ingestion import hand_frames, raw_recordings

    root, _ = release_sample
    data_dir, resource = _config(tmp_path, root)
    result = materialize(
        [raw_recordings], partition_key="hot3d", resources={"openego": resource}, instance=dagster_instance
    )
    assert result.success
    staged = next(
        warehouse.partition_dir(ingest.staging_dir(data_dir), "hand_frames", "hot3d").glob("*.parquet")
    )
    t = pq.read_table(staged)
    f = warehouse.hand_frames_from_arrow(t)
    f.left_joints = f.left_joints.copy()  # arrays from Arrow are read-only views
    f.left_joints[::2, 8] += np.float32(0.05)  # index tip jumps 5 cm every other frame
    rid = t.column("recording_id")
    bad = warehouse.hand_frames_to_arrow(rid[0].as_py(), f).set_column(0, "recording_id", rid)
    pq.write_table(bad, staged)
    result = materialize(
        [raw_recordings, hand_frames],
        selection=[hand_frames],
        partition_key="hot3d",
        resources={"openego": resource},
        instance=dagster_instance,
    )
    evals = {e.check_name: e for e in result.get_asset_check_evaluations()}
    assert not evals["bone_lengths_stable"].passed
    assert evals["visible_joints_finite"].passed


def test_dagster_loads_the_code_location_like_the_ui_does():
    import subprocess
    import sys
    from pathlib import Path

    dagster = str(Path(sys.executable).parent / "dagster")
    p = subprocess.run(
        [dagster, "definitions", "validate", "-m", "orchestration.definitions"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert p.returncode == 0, p.stdout + p.stderr
    assert "Validation successful" in p.stdout + p.stderr
