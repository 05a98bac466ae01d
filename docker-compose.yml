# Production-shaped stack: Postgres for Dagster's instance storage, the Dagster webserver and
# daemon (schedules, sensors, queued runs) over the same code location, Celery workers behind a
# Redis broker for the `ingest_sources_celery` job (docs/scale_out.md), an S3-compatible object
# store (MinIO), and the query API behind a TLS proxy (the API itself is on an internal network only).
# Validate offline: .venv/bin/docker-compose -f docker-compose.yml config --quiet
name: openego

x-openego-env: &openego-env
  DAGSTER_POSTGRES_USER: dagster
  DAGSTER_POSTGRES_PASSWORD: ${DAGSTER_POSTGRES_PASSWORD:-dagster}
  DAGSTER_POSTGRES_DB: dagster
  DAGSTER_POSTGRES_HOST: postgres
  DAGSTER_POSTGRES_PORT: "5432"
  DAGSTER_HOME: /opt/dagster/home
  OPENEGO_DATA_DIR: /data
  OPENEGO_CONFIG: /config/openego.yaml
  OPENEGO_CELERY_BROKER_URL: redis://redis:6379/0
  OPENEGO_CELERY_BACKEND_URL: redis://redis:6379/1
  # The warehouse's Parquet lives in the object store (docs/object_storage.md); its endpoint and
  # keys are the AWS SDK's own variables, read by pyarrow, s3fs and DuckDB's httpfs alike.
  OPENEGO_WAREHOUSE_URI: s3://openego/warehouse
  AWS_ENDPOINT_URL_S3: http://object-store:9000
  AWS_REGION: us-east-1
  AWS_ACCESS_KEY_ID: ${OPENEGO_S3_ACCESS_KEY:-openego}
  AWS_SECRET_ACCESS_KEY: ${OPENEGO_S3_SECRET_KEY:-openego-secret}

# The Dagster services start once Postgres, Redis and the object store are healthy and the
# instance's tables exist (dagster-migrate; otherwise each first user would race to create them).
x-dagster-depends: &dagster-depends
  postgres:
    condition: service_healthy
  redis:
    condition: service_healthy
  object-store-bucket:
    condition: service_completed_successfully
  dagster-migrate:
    condition: service_completed_successfully

x-openego-volumes: &openego-volumes
  - openego-data:/data
  - ./config:/config:ro
  - ${OPENEGO_DATASETS:-./datasets}:/datasets:ro

services:
  postgres:
    image: postgres:16
    environment:
      POSTGRES_USER: dagster
      POSTGRES_PASSWORD: ${DAGSTER_POSTGRES_PASSWORD:-dagster}
      POSTGRES_DB: dagster
    volumes:
      - postgres-data:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U dagster -d dagster"]
      interval: 5s
      timeout: 5s
      retries: 10

  # Celery's broker and result backend (no persistence: a lost task is a failed step Dagster retries).
  redis:
    image: redis:7-alpine
    command: ["redis-server", "--save", "", "--appendonly", "no"]
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 5s
      retries: 10

  # S3-compatible object store for warehouse roots and native datasets on s3://.
  object-store:
    image: minio/minio:latest
    command: ["server", "/data", "--console-address", ":9001"]
    environment:
      MINIO_ROOT_USER: ${OPENEGO_S3_ACCESS_KEY:-openego}
      MINIO_ROOT_PASSWORD: ${OPENEGO_S3_SECRET_KEY:-openego-secret}
    ports:
      - "9000:9000"
      - "9001:9001"
    volumes:
      - object-store-data:/data
    healthcheck:
      test: ["CMD", "mc", "ready", "local"]
      interval: 5s
      timeout: 5s
      retries: 10

  # Creates the warehouse's bucket, once (OPENEGO_WAREHOUSE_URI names it).
  object-store-bucket:
    image: minio/mc:latest
    depends_on:
      object-store:
        condition: service_healthy
    entrypoint: ["/bin/sh", "-c"]
    command:
      - mc alias set store http://object-store:9000 "$$AWS_ACCESS_KEY_ID" "$$AWS_SECRET_ACCESS_KEY" && mc mb --ignore-existing store/openego
    environment:
      AWS_ACCESS_KEY_ID: ${OPENEGO_S3_ACCESS_KEY:-openego}
      AWS_SECRET_ACCESS_KEY: ${OPENEGO_S3_SECRET_KEY:-openego-secret}
    restart: "no"

  # Creates (or upgrades) the Dagster tables in Postgres, once, before anything else uses them.
  dagster-migrate:
    build: .
    image: openego-platform:latest
    command: ["dagster", "instance", "migrate"]
    environment: *openego-env
    restart: "no"
    depends_on:
      postgres:
        condition: service_healthy

  dagster-webserver:
    image: openego-platform:latest
    command: ["dagster-webserver", "-h", "0.0.0.0", "-p", "3000", "-w", "/opt/dagster/home/workspace.yaml"]
    environment: *openego-env
    ports:
      - "3000:3000"
    volumes: *openego-volumes
    depends_on: *dagster-depends
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:3000/server_info')"]
      interval: 10s
      timeout: 5s
      retries: 12

  dagster-daemon:
    image: openego-platform:latest
    command: ["dagster-daemon", "run", "-w", "/opt/dagster/home/workspace.yaml"]
    environment: *openego-env
    volumes: *openego-volumes
    depends_on: *dagster-depends

  # The steps of `ingest_sources_celery` runs, two workers (scale with `--scale celery-worker=N`
  # or more hosts pointing at the same Redis and Postgres). Same image, same code, same volumes.
  celery-worker:
    image: openego-platform:latest
    command:
      - dagster-celery
      - worker
      - start
      - -A
      - dagster_celery.app
      - -y
      - /opt/dagster/home/celery.yaml
      - -n
      - openego
    environment: *openego-env
    volumes: *openego-volumes
    deploy:
      replicas: 2
    depends_on: *dagster-depends
    healthcheck:
      test: ["CMD-SHELL", "celery -b \"$$OPENEGO_CELERY_BROKER_URL\" inspect ping -d \"openego@$$HOSTNAME\" --timeout 5"]
      interval: 15s
      timeout: 10s
      retries: 5

  # The query API is reachable only through the TLS proxy: it has no published port and sits on
  # an internal network (no route out, none in from the host). Keys never cross a network in
  # clear text. See docs/api.md, "Security model".
  api:
    image: openego-platform:latest
    command: ["openego", "serve", "--host", "0.0.0.0", "--port", "8000", "--data-dir", "/data"]
    # Cursors are sealed with <data>/api/server_secret (created 0600 on first start, kept in the
    # volume); replicas behind one proxy must share it (OPENEGO_API_CURSOR_SECRET).
    environment: *openego-env
    expose:
      - "8000"
    networks:
      - api-internal
    volumes:
      - openego-data:/data
    depends_on:
      dagster-webserver:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/healthz')"]
      interval: 10s
      timeout: 5s
      retries: 5

  # TLS termination and the first line of HTTP limits (header size and read timeouts, per-client
  # connection and request rates) in front of the API's own. Certificate and key are the
  # operator's: ./deploy/tls/cert.pem and ./deploy/tls/key.pem.
  api-proxy:
    image: nginx:1.27-alpine
    ports:
      - "443:8443"
    networks:
      - api-internal
      - api-edge
    volumes:
      - ./deploy/nginx.conf:/etc/nginx/nginx.conf:ro
      - ./deploy/tls:/etc/nginx/tls:ro
    depends_on:
      api:
        condition: service_healthy

networks:
  api-internal:
    internal: true
  api-edge: {}

volumes:
  postgres-data:
  openego-data:
  object-store-data:
