"""`dagster dev` serves the code location: the UI's GraphQL lists the assets, their checks and runs."""

from dagster import materialize
from dagster_dev_helpers import graphql, running_dagster_dev

from orchestration.assets.ingestion import INGESTION_ASSETS
from orchestration.resources import OpenEgoResource, save_platform_config
from orchestration.runner import local_instance
from schemas.records import PlatformConfig, SourceRoot


def test_ui_lists_assets_checks_and_the_materialized_partition(release_sample, tmp_path, monkeypatch):
    root, _ = release_sample
    data_dir = tmp_path / "wh"
    cfg = PlatformConfig(
        data_dir=str(data_dir), sources={"hocap": [SourceRoot(reader="openego_release", root=str(root))]}
    )
    save_platform_config(cfg, data_dir / "openego.yaml")
    # local_instance() exports DAGSTER_HOME; set it through monkeypatch so it is undone afterwards.
    monkeypatch.setenv("DAGSTER_HOME", str(data_dir / "dagster_home"))
    instance = local_instance(data_dir)  # the persistent instance the demo uses
    resource = OpenEgoResource(data_dir=str(data_dir))
    assert materialize(
        INGESTION_ASSETS, partition_key="hocap-000", resources={"openego": resource}, instance=instance
    ).success

    with running_dagster_dev(data_dir, data_dir / "dagster_home") as port:
        nodes = graphql(
            port,
            "{ assetNodes { assetKey { path } assetChecksOrError { ... on AssetChecks { checks { name } } } } }",
        )["assetNodes"]
        checks = {
            n["assetKey"]["path"][0]: {c["name"] for c in n["assetChecksOrError"]["checks"]} for n in nodes
        }
        assert {
            "raw_recordings",
            "hand_frames",
            "primitives",
            "quarantine",
            "license_manifest",
            "splits",
            "policy_model",
            "evaluation_metrics",
        } <= set(checks)
        assert "bone_lengths_stable" in checks["hand_frames"] and "splits_disjoint" in checks["splits"]
        mats = graphql(
            port,
            '{ assetOrError(assetKey: {path: ["hand_frames"]}) { ... on Asset { assetMaterializations(limit: 5) { partition } } } }',
        )["assetOrError"]["assetMaterializations"]
        assert [m["partition"] for m in mats] == ["hocap-000"]  # (source, shard) partitions
