# Production-shaped stack: Postgres for Dagster's instance storage, the Dagster webserver and
# daemon (schedules, sensors, queued runs) over the same code location, and the query API.
# Validate offline: .venv/bin/docker-compose -f docker-compose.yml config --quiet
name: openego

x-openego-env: &openego-env
  DAGSTER_POSTGRES_USER: dagster
  DAGSTER_POSTGRES_PASSWORD: ${DAGSTER_POSTGRES_PASSWORD:-dagster}
  DAGSTER_POSTGRES_DB: dagster
  DAGSTER_POSTGRES_HOST: postgres
  DAGSTER_HOME: /opt/dagster/home
  OPENEGO_DATA_DIR: /data
  OPENEGO_CONFIG: /config/openego.yaml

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

  dagster-webserver:
    build: .
    image: openego-platform:latest
    command: ["dagster-webserver", "-h", "0.0.0.0", "-p", "3000", "-w", "/opt/dagster/home/workspace.yaml"]
    environment: *openego-env
    ports:
      - "3000:3000"
    volumes:
      - openego-data:/data
      - ./config:/config:ro
      - ${OPENEGO_DATASETS:-./datasets}:/datasets:ro
    depends_on:
      postgres:
        condition: service_healthy

  dagster-daemon:
    image: openego-platform:latest
    command: ["dagster-daemon", "run", "-w", "/opt/dagster/home/workspace.yaml"]
    environment: *openego-env
    volumes:
      - openego-data:/data
      - ./config:/config:ro
      - ${OPENEGO_DATASETS:-./datasets}:/datasets:ro
    depends_on:
      postgres:
        condition: service_healthy
      dagster-webserver:
        condition: service_started

  api:
    image: openego-platform:latest
    command: ["openego", "serve", "--host", "0.0.0.0", "--port", "8000", "--data-dir", "/data"]
    environment: *openego-env
    ports:
      - "8000:8000"
    volumes:
      - openego-data:/data
    depends_on:
      dagster-webserver:
        condition: service_started
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/healthz')"]
      interval: 10s
      timeout: 5s
      retries: 5

volumes:
  postgres-data:
  openego-data:
