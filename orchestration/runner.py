"""Materialize the assets in-process (what `openego demo` and `openego ingest` do), on a
persistent Dagster instance under <data-dir>/dagster_home so the UI shows the runs afterwards."""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from pathlib import Path

from dagster import DagsterInstance, materialize

from orchestration.assets.ingestion import INGESTION_ASSETS
from orchestration.resources import CONFIG_FILE, OpenEgoResource

DAGSTER_YAML = """# Local instance for the demo; docker-compose.yml uses Postgres instead (deploy/dagster.yaml).
telemetry:
  enabled: false
"""


def dagster_home(data_dir: str | Path) -> Path:
    return (Path(data_dir) / "dagster_home").resolve()


def local_instance(data_dir: str | Path) -> DagsterInstance:
    """A persistent instance in <data-dir>/dagster_home (unless DAGSTER_HOME is already set)."""
    home = Path(os.environ.get("DAGSTER_HOME") or dagster_home(data_dir))
    home.mkdir(parents=True, exist_ok=True)
    if not (home / "dagster.yaml").exists():
        (home / "dagster.yaml").write_text(DAGSTER_YAML)
    os.environ["DAGSTER_HOME"] = str(home)
    return DagsterInstance.get()


class MaterializationFailed(RuntimeError):
    pass


def materialize_sources(
    data_dir: str | Path,
    sources: Iterable[str],
    *,
    instance: DagsterInstance | None = None,
    on_source: Callable[[str], None] | None = None,
    raise_on_error: bool = True,
    log_level: str = "WARNING",
) -> dict[str, bool]:
    """Run the ingestion assets for each source partition; the config is <data-dir>/openego.yaml."""
    data_dir = Path(data_dir)
    resource = OpenEgoResource(config_path=str(data_dir / CONFIG_FILE), data_dir=str(data_dir))
    instance = instance or local_instance(data_dir)
    out: dict[str, bool] = {}
    for source in sources:
        if on_source:
            on_source(source)
        result = materialize(
            INGESTION_ASSETS,
            partition_key=source,
            resources={"openego": resource},
            instance=instance,
            raise_on_error=raise_on_error,
            tags={"openego/source": source},
            run_config={"loggers": {"console": {"config": {"log_level": log_level}}}},
        )
        out[source] = result.success
        if not result.success and raise_on_error:
            raise MaterializationFailed(f"materializing {source} failed")
    return out
