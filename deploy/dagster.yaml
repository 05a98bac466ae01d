# Dagster instance for docker-compose (and tests/test_instance_postgres.py, which runs it against a
# real PostgreSQL): run, event-log and schedule storage in Postgres, from the DAGSTER_POSTGRES_* env.
storage:
  postgres:
    postgres_db:
      username:
        env: DAGSTER_POSTGRES_USER
      password:
        env: DAGSTER_POSTGRES_PASSWORD
      hostname:
        env: DAGSTER_POSTGRES_HOST
      db_name:
        env: DAGSTER_POSTGRES_DB
      port:
        env: DAGSTER_POSTGRES_PORT
      # dagster-postgres ships psycopg2; SQLAlchemy 2.1's plain `postgresql://` means psycopg 3.
      scheme: postgresql+psycopg2
run_coordinator:
  module: dagster.core.run_coordinator
  class: QueuedRunCoordinator
  config:
    max_concurrent_runs: 2
    # Ingest runs carry openego/pool (orchestration/partitions.py POOLS_OF_SOURCES, docs/scale_out.md):
    # hand-detection shards (CaptainCook4D, HOI4D) one at a time, pose-only shards two at a time.
    tag_concurrency_limits:
      - key: openego/pool
        value: detection
        limit: 1
      - key: openego/pool
        value: pose
        limit: 2
run_launcher:
  module: dagster.core.launcher
  class: DefaultRunLauncher
telemetry:
  enabled: false
