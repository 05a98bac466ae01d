"""Settings of the query API (environment variables OPENEGO_API_*, or constructor arguments).

Part of the platform's settings (orchestration.settings.Settings.api_settings, which gives it the
platform's data directory and the YAML file's `api:` mapping); docs/configuration.md lists them."""

from __future__ import annotations

from pathlib import Path

from pydantic import AliasChoices, Field, SecretStr
from pydantic_settings import BaseSettings, SettingsConfigDict

from schemas.records import DEFAULT_DATA_DIR


class ApiSettings(BaseSettings):
    """Where the warehouse is and how the server answers."""

    model_config = SettingsConfigDict(env_prefix="OPENEGO_API_", extra="ignore", populate_by_name=True)

    # The platform's one data directory: OPENEGO_DATA_DIR, like every other part.
    data_dir: Path = Field(
        default=Path(DEFAULT_DATA_DIR),
        validation_alias=AliasChoices("OPENEGO_DATA_DIR"),
        description="the platform's data directory",
    )
    host: str = "127.0.0.1"
    port: int = Field(default=8000, ge=0, le=65535)
    workers: int = Field(
        default=1,
        ge=1,
        le=64,
        description="server processes sharing one socket and one mapped index (`openego serve --workers`)",
    )
    default_limit: int = Field(default=50, ge=1)
    max_limit: int = Field(default=1000, ge=1, le=1000, description="largest page a client may ask for")
    duckdb_memory_limit: str = Field(default="1GB", description="per-server DuckDB memory cap")
    duckdb_threads: int = Field(default=2, ge=1)
    keep_alive_s: int = Field(
        default=75, ge=1, description="seconds an idle HTTP connection is kept open (uvicorn's is 5)"
    )
    index_check_interval_s: float = Field(
        default=5.0, ge=0.0, description="how often the server looks for a changed warehouse"
    )
    # --- security and budgets (docs/api.md, "Security model") ---
    cursor_secret: SecretStr | None = Field(
        default=None,
        description="secret that seals cursors (>= 16 bytes); default: <data-dir>/api/server_secret, "
        "created 0600 on first start. Servers behind one load balancer must share it.",
    )
    header_timeout_s: float = Field(
        default=10.0, gt=0, description="a request head (line and headers) must arrive within this"
    )
    max_header_bytes: int = Field(default=32 * 1024, ge=1024, description="request line + headers")
    max_headers: int = Field(default=100, ge=8, description="header lines per request")
    max_connections: int = Field(
        default=1000, ge=1, description="open connections and running requests; beyond it, 503"
    )
    query_threads: int = Field(default=8, ge=1, description="worker threads doing query work")
    query_deadline_s: float = Field(
        default=5.0, gt=0, description="a request still working after this answers 503 and stops"
    )
    rate_per_s: float = Field(
        default=50.0, ge=0, description="requests a second per key (0: no limit), all workers together"
    )
    rate_burst: int = Field(default=100, ge=1)
    max_in_flight_per_key: int = Field(
        default=4, ge=1, description="running requests per key, per worker process"
    )
    docs_assets_dir: Path | None = Field(
        default=None,
        description="folder with swagger-ui-bundle.js and swagger-ui.css for /docs; without it "
        "(and without the swagger-ui-bundle package) /docs is off: the page never loads a CDN",
    )
