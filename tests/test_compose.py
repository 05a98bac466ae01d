"""docker-compose.yml is valid Compose v2 (compose-go from PyPI validates it offline)."""

import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parent.parent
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
    assert {"postgres", "dagster-webserver", "dagster-daemon", "api"} <= set(services)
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
