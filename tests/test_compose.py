"""docker-compose.yml is valid Compose v2 (compose-go from PyPI validates it offline)."""

import re
import shutil
import subprocess
import sys
from pathlib import Path
from urllib.parse import urlparse

import pytest
import yaml

REPO = Path(__file__).resolve().parent.parent
CONDITIONS = {"service_started", "service_healthy", "service_completed_successfully"}
COMPOSE = shutil.which("docker-compose", path=str(Path(sys.executable).parent))


def _problems(path: Path) -> str:
    """What `config --quiet` says is wrong ('' when valid); compose-go may exit 0 yet print an error."""
    p = subprocess.run(
        [COMPOSE, "-f", str(path), "config", "--quiet"], capture_output=True, text=True, timeout=60
    )
    return f"exit {p.returncode}: {p.stderr}" if p.returncode or p.stderr.strip() else ""


@pytest.mark.skipif(COMPOSE is None, reason="compose-go (dev extra) is not installed")
def test_compose_file_is_valid_and_has_the_stack():
    assert _problems(REPO / "docker-compose.yml") == ""
    services = yaml.safe_load((REPO / "docker-compose.yml").read_text())["services"]
    assert {
        "postgres",
        "redis",
        "object-store",
        "object-store-bucket",
        "dagster-migrate",
        "dagster-webserver",
        "dagster-daemon",
        "celery-worker",
        "api",
        "api-proxy",
    } <= set(services)
    assert services["dagster-daemon"]["command"][:2] == ["dagster-daemon", "run"]
    dagster_yaml = yaml.safe_load((REPO / "deploy" / "dagster.yaml").read_text())
    assert "postgres" in dagster_yaml["storage"]


@pytest.mark.skipif(COMPOSE is None, reason="compose-go (dev extra) is not installed")
def test_compose_validation_rejects_a_broken_file(tmp_path):
    broken = tmp_path / "docker-compose.yml"
    text = (
        (REPO / "docker-compose.yml")
        .read_text()
        .replace("condition: service_healthy", "condition: sometimes", 1)
    )
    broken.write_text(text)
    assert "condition" in _problems(broken)


def test_compose_stack_is_wired_together(monkeypatch):
    """Every dependency waits on a condition the other service can meet (a healthcheck for
    service_healthy); the workers, executor settings, instance and object store point at the
    services that exist; the Celery workers run two replicas with the config the image ships."""
    services = yaml.safe_load((REPO / "docker-compose.yml").read_text())["services"]
    for name, svc in services.items():
        for dep, cond in (svc.get("depends_on") or {}).items():
            assert dep in services, (name, dep)
            assert cond["condition"] in CONDITIONS, (name, dep)
            if cond["condition"] == "service_healthy":
                assert "healthcheck" in services[dep], f"{name} waits for {dep}, which has no healthcheck"
    for name in ("dagster-webserver", "dagster-daemon", "celery-worker"):
        deps = services[name]["depends_on"]
        assert {"postgres", "redis", "object-store-bucket"} <= set(deps), name  # the store, with its bucket
        assert deps["dagster-migrate"]["condition"] == "service_completed_successfully", name
    assert services["dagster-migrate"]["command"] == ["dagster", "instance", "migrate"]

    worker = services["celery-worker"]
    assert worker["deploy"]["replicas"] == 2
    assert worker["command"][:5] == ["dagster-celery", "worker", "start", "-A", "dagster_celery.app"]
    config_in_image = worker["command"][worker["command"].index("-y") + 1]
    assert config_in_image == "/opt/dagster/home/celery.yaml"
    assert re.search(
        r"^COPY .*deploy/celery\.yaml /opt/dagster/home/$", (REPO / "Dockerfile").read_text(), re.M
    )
    celery_yaml = yaml.safe_load((REPO / "deploy" / "celery.yaml").read_text())["execution"]["config"]
    env = worker["environment"]
    assert celery_yaml == {
        "broker": {"env": "OPENEGO_CELERY_BROKER_URL"},
        "backend": {"env": "OPENEGO_CELERY_BACKEND_URL"},
    }
    for var in ("OPENEGO_CELERY_BROKER_URL", "OPENEGO_CELERY_BACKEND_URL"):
        assert (
            urlparse(env[var]).hostname == "redis"
            and env[var] == services["dagster-daemon"]["environment"][var]
        )
    assert env["DAGSTER_POSTGRES_HOST"] in services
    assert urlparse(env["AWS_ENDPOINT_URL_S3"]).hostname == "object-store"
    # The warehouse's bucket is made before any Dagster service starts.
    bucket = urlparse(env["OPENEGO_WAREHOUSE_URI"]).netloc
    init = services["object-store-bucket"]
    assert f"store/{bucket}" in " ".join(init["command"]) and init["restart"] == "no"
    # The platform settings read that environment (the executor's broker, the warehouse URI).
    from orchestration.settings import Settings

    for var in ("OPENEGO_CELERY_BROKER_URL", "OPENEGO_CELERY_BACKEND_URL", "OPENEGO_WAREHOUSE_URI"):
        monkeypatch.setenv(var, env[var])
    settings = Settings.load()
    assert (settings.celery_broker_url, settings.celery_backend_url, settings.warehouse_uri) == (
        "redis://redis:6379/0",
        "redis://redis:6379/1",
        "s3://openego/warehouse",
    )
