# Dagster instance of the Kubernetes deployment (kustomization.yaml puts it in the ConfigMap
# `dagster-instance`, mounted at $DAGSTER_HOME in every Dagster pod): storage in Postgres, each run
# launched as a Kubernetes Job by dagster_k8s.K8sRunLauncher; the code location orchestration.k8s
# then runs each step as a Job of its own (k8s_job_executor, which inherits this launcher's config).
storage:
  postgres:
    postgres_db:
      username:
        env: DAGSTER_POSTGRES_USER
      # K8sRunLauncher passes the secret below to run pods as DAGSTER_PG_PASSWORD.
      password:
        env: DAGSTER_PG_PASSWORD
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
    max_concurrent_runs: 16
run_launcher:
  module: dagster_k8s
  class: K8sRunLauncher
  config:
    job_namespace: openego
    service_account_name: openego-dagster
    instance_config_map: dagster-instance
    postgres_password_secret: openego-postgres
    dagster_home: /opt/dagster/home
    image_pull_policy: IfNotPresent
    load_incluster_config: true
    env_config_maps:
      - openego-env
    # Runs and steps read and write the same warehouse and datasets.
    volumes:
      - name: openego-data
        persistentVolumeClaim:
          claimName: openego-data
      - name: openego-datasets
        persistentVolumeClaim:
          claimName: openego-datasets
    volume_mounts:
      - name: openego-data
        mountPath: /data
      - name: openego-datasets
        mountPath: /datasets
        readOnly: true
telemetry:
  enabled: false
