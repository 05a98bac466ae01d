"""Settings of the query API (environment variables OPENEGO_API_*, or constructor arguments)."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


class ApiSettings(BaseSettings):
    """Where the warehouse is and how the server answers."""

    model_config = SettingsConfigDict(env_prefix="OPENEGO_API_", extra="ignore")

    data_dir: Path = Field(default=Path("data/demo"), description="the platform's data directory")
    host: str = "127.0.0.1"
    port: int = Field(default=8000, ge=0, le=65535)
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
