"""Dagster's own distributed executors over the same assets (docs/scale_out.md, "Across machines").

- `ingest_sources_celery`: the ingest job on `dagster_celery.celery_executor`; every step is a Celery
  task that any worker (`dagster-celery worker start -A dagster_celery.app -y deploy/celery.yaml`)
  with this code and the same Dagster instance may run. The broker and result backend are the
  platform settings `celery_broker_url` / `celery_backend_url`, read when a run's config is
  resolved (in the process launching the run), so importing the definitions needs neither.
- `k8s_defs` (orchestration/k8s.py): the same assets and jobs with `dagster_k8s.k8s_job_executor`,
  one Kubernetes Job per step, for the user code deployment in deploy/k8s/.

The demo's `ingest_sources` job keeps Dagster's default executor.
"""

from __future__ import annotations

from typing import Any

from dagster import AssetSelection, ExecutorDefinition, define_asset_job
from dagster_celery import celery_executor

from orchestration.settings import Settings

INGEST_CELERY_JOB = "ingest_sources_celery"


def celery_config(settings: Settings) -> dict[str, Any]:
    """The celery executor's config from the settings (also what deploy/celery.yaml gives workers)."""
    return {"broker": settings.celery_broker_url, "backend": settings.celery_backend_url}


def _celery_config_from_settings(_: Any) -> dict[str, Any]:
    return celery_config(Settings.load())


celery_from_settings: ExecutorDefinition = celery_executor.configured(
    _celery_config_from_settings, name="celery_from_settings", config_schema={}
)

ingest_celery_job = define_asset_job(
    INGEST_CELERY_JOB,
    selection=AssetSelection.groups("ingestion"),
    executor_def=celery_from_settings,
    description="The ingest job with every step a Celery task (broker: the `celery_broker_url` setting).",
)
