"""`dagster dev` serves the code location: the UI's GraphQL lists the assets, their checks and runs."""

import json
import os
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

from dagster import materialize

from bench.server import free_port
from orchestration.assets.ingestion import INGESTION_ASSETS
from orchestration.resources import OpenEgoResource, save_platform_config
from orchestration.runner import local_instance
from schemas.records import PlatformConfig, SourceRoot


def _graphql(port: int, query: str) -> dict:
    req = urllib.request.Request(
        f"http://127.0.0.1:{port}/graphql",
        data=json.dumps({"query": query}).encode(),
        headers={"Content-Type": "application/json"},
    )
    with urllib.request.urlopen(req, timeout=30) as r:
        return json.loads(r.read())["data"]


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

    port = free_port()
    env = os.environ | {"DAGSTER_HOME": str(data_dir / "dagster_home"), "OPENEGO_DATA_DIR": str(data_dir)}
    dagster = str(Path(sys.executable).parent / "dagster")
    # Its own process group (like `set -m`): dagster dev then stops on SIGTERM with all its children.
    proc = subprocess.Popen(
        [dagster, "dev", "-m", "orchestration.definitions", "-h", "127.0.0.1", "-p", str(port)],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        deadline = time.time() + 180
        nodes = None
        while time.time() < deadline and proc.poll() is None:
            try:
                nodes = _graphql(
                    port,
                    "{ assetNodes { assetKey { path } assetChecksOrError { ... on AssetChecks { checks { name } } } } }",
                )["assetNodes"]
                break
            except OSError:
                time.sleep(2)
        assert nodes is not None, "dagster dev did not answer within 180 s"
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
        mats = _graphql(
            port,
            '{ assetOrError(assetKey: {path: ["hand_frames"]}) { ... on Asset { assetMaterializations(limit: 5) { partition } } } }',
        )["assetOrError"]["assetMaterializations"]
        assert [m["partition"] for m in mats] == ["hocap-000"]  # (source, shard) partitions
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
