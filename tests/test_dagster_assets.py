"""Real Dagster materializations of the ingestion assets, their checks, and the code location."""

import numpy as np
from dagster import AssetKey, materialize

from openego_assets import warehouse
from openego_assets.shards import partition_keys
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


def _source_run(source):
    """Run tags of a backfill run over all of a source's shards (a key range)."""
    keys = partition_keys(source)
    return {"dagster/asset_partition_range_start": keys[0], "dagster/asset_partition_range_end": keys[-1]}


def test_definitions_load_with_the_asset_keys_and_checks():
    from orchestration.definitions import defs

    graph = defs.resolve_asset_graph()
    keys = {k.to_user_string() for k in graph.get_all_asset_keys()}
    assert {"raw_recordings", "hand_frames", "primitives", "quarantine", "license_manifest", "splits"} <= keys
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
            INGESTION_ASSETS,
            tags=_source_run(source),
            resources={"openego": resource},
            instance=dagster_instance,
        )
        assert result.success
        evals = result.get_asset_check_evaluations()
        assert len(evals) == 9
        assert all(e.passed for e in evals), [(e.check_name, e.description) for e in evals if not e.passed]
    con = warehouse.connect(data_dir)
    assert con.execute("select count(distinct source) from recordings").fetchone()[0] == 6
    assert con.execute("select count(*) from hand_frames").fetchone()[0] == sum(
        t.recording.num_frames for t in truth.values()
    )
    assert con.execute("select count(*) from license_manifest").fetchone()[0] == 6
    mats = dagster_instance.fetch_materializations(AssetKey("hand_frames"), limit=500).records
    assert {m.partition_key for m in mats} == set(partition_keys())  # every (source, shard) key
    # Materializing again reads nothing: every shard's files are unchanged.
    again = materialize(
        INGESTION_ASSETS,
        tags=_source_run("egodex"),
        resources={"openego": resource},
        instance=dagster_instance,
    )
    (mat, *_) = [
        m for m in again.get_asset_materialization_events() if m.asset_key == AssetKey("hand_frames")
    ]
    meta = mat.materialization.metadata
    assert meta["all_skipped"].value is True and len(meta["skipped"].value) == 128
    assert meta["shards_read"].value == []


def test_bone_length_check_fails_on_corrupted_joints_and_blocks_training(
    release_sample, tmp_path, dagster_instance, monkeypatch
):
    """A check that can fail: the reader hands back an index tip that jumps 5 cm every other frame.
    The data is published (it is not a read failure), the ERROR check fails, and the training
    asset refuses to run on it until the source is fixed."""
    from openego_assets.sources.openego_release import OpenEgoReleaseReader
    from orchestration.check_gate import failed_error_checks
    from orchestration.training_assets import policy_model

    root, _ = release_sample
    data_dir, resource = _config(tmp_path, root)
    real_read = OpenEgoReleaseReader.read

    def stretched(self, ref):
        data = real_read(self, ref)
        f = data.frames
        f.left_joints = f.left_joints.copy()
        f.left_joints[::2, 8] += np.float32(0.05)
        return data

    monkeypatch.setattr(OpenEgoReleaseReader, "read", stretched)
    result = materialize(
        INGESTION_ASSETS,
        tags=_source_run("hot3d"),
        resources={"openego": resource},
        instance=dagster_instance,
    )
    assert result.success
    evals = {e.check_name: e for e in result.get_asset_check_evaluations()}
    assert not evals["bone_lengths_stable"].passed
    assert evals["visible_joints_finite"].passed
    (bad,) = failed_error_checks(dagster_instance)
    assert (bad.asset, bad.check, bad.partition) == (
        "hand_frames",
        "bone_lengths_stable",
        "hot3d-000..hot3d-003",
    )
    blocked = materialize(
        [policy_model],
        resources={"openego": resource},
        instance=dagster_instance,
        raise_on_error=False,
        run_config={"ops": {"policy_model": {"config": {"steps": 1}}}},
    )
    assert not blocked.success
    (failure,) = [e for e in blocked.all_events if e.is_step_failure]
    assert "bone_lengths_stable" in str(failure.step_failure_data.error)
    # Re-ingesting the fixed data clears the block (forced: the native files did not change, only
    # the reader did, so an incremental run would skip every shard).
    monkeypatch.setattr(OpenEgoReleaseReader, "read", real_read)
    assert materialize(
        INGESTION_ASSETS,
        tags=_source_run("hot3d"),
        resources={"openego": resource.model_copy(update={"force": True})},
        instance=dagster_instance,
    ).success
    assert failed_error_checks(dagster_instance) == []


def test_one_multi_asset_reads_each_source_once():
    from orchestration.assets.ingestion import ingest_source

    assert {k.to_user_string() for k in ingest_source.keys} == {
        "raw_recordings",
        "hand_frames",
        "primitives",
        "quarantine",
        "primitive_scores",
    }
    assert not ingest_source.can_subset  # its tables are published together or not at all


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
