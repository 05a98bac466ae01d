"""The Dagster code location: `dagster dev -m orchestration.definitions`.

The `openego` resource reads the platform settings (OPENEGO_CONFIG, OPENEGO_DATA_DIR, ...; see
docs/configuration.md) when a run uses it, so the same definitions serve the demo and a deployment.
"""

from __future__ import annotations

from dagster import AssetSelection, Definitions, define_asset_job

from orchestration.assets.ingestion import INGESTION_ASSETS
from orchestration.distributed import ingest_celery_job
from orchestration.resources import OpenEgoResource
from orchestration.training_assets import (
    TRAINING_ASSETS,
    TRAINING_CHECKS,
    TRAINING_JOBS,
    TRAINING_SCHEDULES,
    TRAINING_SENSORS,
)

ingest_job = define_asset_job(
    "ingest_sources",
    selection=AssetSelection.groups("ingestion"),
    description="Read every configured root of a source into the warehouse (one run per source partition).",
)

resources = {"openego": OpenEgoResource()}

defs = Definitions(
    assets=[*INGESTION_ASSETS, *TRAINING_ASSETS],
    asset_checks=[*TRAINING_CHECKS],
    jobs=[ingest_job, ingest_celery_job, *TRAINING_JOBS],
    schedules=[*TRAINING_SCHEDULES],
    sensors=[*TRAINING_SENSORS],
    resources=resources,
)
