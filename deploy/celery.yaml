# Celery worker config (`dagster-celery worker start -A dagster_celery.app -y deploy/celery.yaml`):
# the same broker and result backend as the `ingest_sources_celery` job's executor, from the platform
# settings' environment variables (docs/configuration.md). The file has the shape of a run config's
# `execution` block, which is what dagster-celery reads. Workers also need this code on their path
# and the runs' Dagster instance (DAGSTER_HOME; Postgres in docker-compose.yml).
execution:
  config:
    broker:
      env: OPENEGO_CELERY_BROKER_URL
    backend:
      env: OPENEGO_CELERY_BACKEND_URL
