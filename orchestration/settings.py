"""The platform's one settings object: YAML file + environment (prefix `OPENEGO_`) + arguments.

Built at the edges only (the `openego` command, the Dagster resource, the API app); domain code
(`openego_assets/`, `schemas/`, `training/`) receives the values as arguments and never reads the
environment. Precedence, highest first: constructor arguments (command-line options), environment
variables, the YAML file, the defaults. The YAML file is `$OPENEGO_CONFIG`, else
`<data-dir>/openego.yaml` when it exists; it also holds the `PlatformConfig` (sources, splits).
Every setting is listed in docs/configuration.md.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml
from pydantic import Field, SecretStr
from pydantic_settings import BaseSettings, SettingsConfigDict

from api.settings import ApiSettings
from openego_assets.detection.model import default_model_dir
from schemas.records import DEFAULT_DATA_DIR

ENV_PREFIX = "OPENEGO_"
CONFIG_FILE = "openego.yaml"  # the config kept beside a data dir's warehouse
DEFAULT_MAX_QUARANTINE = 0.5
# YAML key -> settings field (the MANO folder keeps PlatformConfig's key `mano_model_dir`).
YAML_KEYS: dict[str, str] = {
    "data_dir": "data_dir",
    "model_dir": "model_dir",
    "mano_model_dir": "mano_dir",
    "max_quarantine_fraction": "max_quarantine_fraction",
    "ingest_workers": "ingest_workers",
    "detection_workers": "detection_workers",
    "warehouse_uri": "warehouse_uri",
    "api": "api",
    "annotator_url": "annotator_url",
    "annotator_model": "annotator_model",
    "annotator_timeout_s": "annotator_timeout_s",
    "celery_broker_url": "celery_broker_url",
    "celery_backend_url": "celery_backend_url",
}


class Settings(BaseSettings):
    """Where the data, the hand model and MANO are; how strict ingest is; how the API serves."""

    model_config = SettingsConfigDict(env_prefix=ENV_PREFIX, extra="ignore")

    config: Path | None = Field(default=None, description="YAML file with these settings and the sources")
    data_dir: Path = Field(default=Path(DEFAULT_DATA_DIR), description="warehouse folder")
    model_dir: Path = Field(
        default_factory=default_model_dir, description="folder holding hand_landmarker.task"
    )
    mano_dir: Path | None = Field(
        default=None, description="folder with MANO_RIGHT.pkl / MANO_LEFT.pkl for HOI4D and HO-Cap"
    )
    max_quarantine_fraction: float | None = Field(
        default=DEFAULT_MAX_QUARANTINE,
        ge=0.0,
        le=1.0,
        description="above this fraction of a source's recordings quarantined, its ingest fails",
    )
    # The vision-language annotator (`openego annotate --annotator vlm`; docs/annotators.md).
    annotator_url: str | None = Field(
        default=None, description="OpenAI-compatible endpoint base URL, e.g. http://127.0.0.1:8080/v1"
    )
    annotator_model: str | None = Field(default=None, description="model name the endpoint serves")
    annotator_api_key: SecretStr | None = Field(
        default=None, description="bearer key for the endpoint (never logged)"
    )
    annotator_timeout_s: float = Field(default=60.0, gt=0, description="seconds per answer (whole answer)")
    # Across machines (docs/scale_out.md): the Celery executor's broker and result backend. (The
    # object store's endpoint and keys are the AWS SDK's own AWS_* variables: docs/object_storage.md.)
    celery_broker_url: str = Field(
        default="redis://localhost:6379/0", description="Celery broker of the `ingest_sources_celery` job"
    )
    celery_backend_url: str = Field(
        default="redis://localhost:6379/1", description="Celery result backend of the same job"
    )
    ingest_workers: int = Field(
        default=1, ge=1, description="processes running shard runs at once (`openego ingest --workers`)"
    )
    detection_workers: int = Field(
        default=1,
        ge=1,
        description="of those, at most this many for sources whose reader runs hand detection",
    )
    warehouse_uri: str | None = Field(
        default=None,
        description="s3://bucket/prefix for the warehouse's Parquet (default: <data-dir>/warehouse); "
        "binds the data dir on first use (<data-dir>/warehouse.json), credentials from the AWS environment",
    )
    # The API's own settings (env OPENEGO_API_*, YAML key `api:`); see api_settings().
    api: dict[str, Any] = Field(default_factory=dict, exclude=True)

    @classmethod
    def load(cls, **given: Any) -> Settings:
        """Arguments (None = not given) over the environment over the YAML file over the defaults."""
        given = {k: v for k, v in given.items() if v is not None}
        first = cls(**given)  # arguments + environment + defaults: says where the YAML file is
        path = first.config_file()
        raw = read_yaml(path) if path else {}
        from_yaml = {field: raw[key] for key, field in YAML_KEYS.items() if key in raw}
        explicit = {k: getattr(first, k) for k in first.model_fields_set}
        return cls(**{**from_yaml, **explicit, "config": path})

    def bind_warehouse(self) -> None:
        """Bind the data dir to `warehouse_uri` when one is set (an error if bound elsewhere)."""
        if self.warehouse_uri:
            from openego_assets.storage import bind_warehouse

            bind_warehouse(self.data_dir, self.warehouse_uri)

    def config_file(self) -> Path | None:
        """The YAML file: `config`, else <data-dir>/openego.yaml when it exists, else None."""
        if self.config is not None:
            return self.config
        beside = self.data_dir / CONFIG_FILE
        return beside if beside.exists() else None

    def api_settings(self, **given: Any) -> ApiSettings:
        """The API's settings: arguments over OPENEGO_API_* over the YAML `api:` mapping; the data
        directory is this object's."""
        env = ApiSettings(data_dir=self.data_dir)  # reads OPENEGO_API_*
        explicit = {k: getattr(env, k) for k in env.model_fields_set}
        args = {k: v for k, v in given.items() if v is not None}
        return ApiSettings(**{**self.api, **explicit, **args, "data_dir": self.data_dir})


def read_yaml(path: str | Path) -> dict[str, Any]:
    """The mapping in a YAML config file (a clear error when it is missing or not a mapping)."""
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"{p}: OpenEgo config file does not exist")
    raw = yaml.safe_load(p.read_text()) or {}
    if not isinstance(raw, dict):
        raise ValueError(f"{p}: expected a mapping at the top level")
    return raw
