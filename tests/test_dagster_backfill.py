"""A backfill over all shards of a source launched the way the UI launches it: the webserver's
GraphQL `launchPartitionBackfill`, carried out by the daemon of a real `dagster dev` on loopback."""

import time

from dagster_dev_helpers import graphql, running_dagster_dev

from openego_assets import warehouse
from openego_assets.shards import partition_keys, shard_count
from orchestration.resources import save_platform_config
from schemas.records import PlatformConfig, SourceRoot

SOURCE = "hoi4d"  # 4 shards: a backfill over the source is 4 partitions
ASSETS = ["raw_recordings", "hand_frames", "primitives", "quarantine", "primitive_scores"]


LAUNCH = """
mutation Launch($params: LaunchBackfillParams!) {
  launchPartitionBackfill(backfillParams: $params) {
    __typename
    ... on LaunchBackfillSuccess { backfillId }
    ... on PythonError { message }
    ... on InvalidSubsetError { message }
  }
}"""

STATUS = """
query Status($id: String!) {
  partitionBackfillOrError(backfillId: $id) {
    __typename
    ... on PartitionBackfill { status numPartitions partitionNames }
    ... on PythonError { message }
  }
}"""


def test_a_ui_backfill_over_a_sources_shards_materializes_every_shard(release_sample, tmp_path):
    root, _ = release_sample
    data_dir = tmp_path / "wh"
    cfg = PlatformConfig(
        data_dir=str(data_dir), sources={SOURCE: [SourceRoot(reader="openego_release", root=str(root))]}
    )
    save_platform_config(cfg, data_dir / "openego.yaml")
    keys = [k for k in partition_keys() if k.startswith(f"{SOURCE}-")]
    assert len(keys) == shard_count(SOURCE) == 4

    home = data_dir / "dagster_home"
    home.mkdir(parents=True)
    with running_dagster_dev(data_dir, home, log=tmp_path / "dagster-dev.log") as port:
        launched = graphql(
            port,
            LAUNCH,
            {"params": {"assetSelection": [{"path": [a]} for a in ASSETS], "partitionNames": keys}},
        )["launchPartitionBackfill"]
        assert launched["__typename"] == "LaunchBackfillSuccess", launched
        backfill_id = launched["backfillId"]

        deadline = time.time() + 420  # the daemon picks it up, then one run per 32 shards
        status = None
        while time.time() < deadline:
            status = graphql(port, STATUS, {"id": backfill_id})["partitionBackfillOrError"]
            if status.get("status") in (
                "COMPLETED",
                "COMPLETED_SUCCESS",
                "FAILED",
                "COMPLETED_FAILED",
                "CANCELED",
            ):
                break
            time.sleep(3)
        assert status is not None and status["status"] in ("COMPLETED", "COMPLETED_SUCCESS"), status
        assert sorted(status["partitionNames"]) == keys

        # Every shard of the source was materialized, each in its own folder with its manifest.
        mats = graphql(
            port,
            '{ assetOrError(assetKey: {path: ["hand_frames"]}) '
            "{ ... on Asset { assetMaterializations(limit: 20) { partition runId } } } }",
        )["assetOrError"]["assetMaterializations"]
        assert sorted(m["partition"] for m in mats) == keys
        assert len({m["runId"] for m in mats}) == 1  # one run: the backfill policy's 32-shard runs
        recordings = warehouse.read_table(data_dir, "recordings", [SOURCE])
        assert recordings.num_rows > 0
        assert all(
            warehouse.read_manifest(data_dir, SOURCE, k) is not None for k in range(shard_count(SOURCE))
        )
        frames = warehouse.read_table(data_dir, "hand_frames", [SOURCE])
        assert set(frames.column("recording_id").to_pylist()) == set(
            recordings.column("recording_id").to_pylist()
        )
