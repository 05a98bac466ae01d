"""The Dagster code location: `dagster dev -m orchestration.definitions`."""

from __future__ import annotations

import os

from dagster import AssetSelection, Definitions, define_asset_job

from orchestration.assets.ingestion import INGESTION_ASSETS
from orchestration.resources import ENV_CONFIG, ENV_DATA_DIR, OpenEgoResource

ingest_job = define_asset_job(
    "ingest_sources",
    selection=AssetSelection.groups("ingestion"),
    description="Read every configured root of a source into the warehouse (one run per source partition).",
)

resources = {
    "openego": OpenEgoResource(
        config_path=os.environ.get(ENV_CONFIG),
        data_dir=os.environ.get(ENV_DATA_DIR, "data/demo"),
    )
}

defs = Definitions(assets=[*INGESTION_ASSETS], jobs=[ingest_job], resources=resources)
