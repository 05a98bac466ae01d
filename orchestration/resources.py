"""Dagster resources: where the warehouse is and where each source is read from."""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import yaml
from dagster import ConfigurableResource

from openego_assets.detection.model import model_path
from orchestration.settings import CONFIG_FILE, Settings, read_yaml
from schemas.records import PlatformConfig, SourceRoot

__all__ = ["CONFIG_FILE", "OpenEgoResource", "Settings", "load_platform_config", "save_platform_config"]

# Readers that take these options (filled from the settings unless a root sets its own).
MANO_READERS = ("hoi4d", "hocap")
DETECTION_READERS = ("captaincook4d", "hoi4d")


@contextmanager
def config_lock(path: str | Path) -> Iterator[None]:
    """Serialize read-modify-write of a config file (two `openego ingest` runs at once)."""
    import fcntl

    lock = Path(path).with_name(f".{Path(path).name}.lock")
    lock.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)


def save_platform_config(cfg: PlatformConfig, path: str | Path) -> Path:
    """Write the config as YAML (temp file, then rename); the file's other settings stay."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    kept = {k: v for k, v in (read_yaml(path) if path.exists() else {}).items() if k not in PLATFORM_KEYS}
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(yaml.safe_dump({**json.loads(cfg.model_dump_json()), **kept}, sort_keys=False))
    os.replace(tmp, path)
    return path


PLATFORM_KEYS = frozenset(PlatformConfig.model_fields)


def load_platform_config(settings: Settings) -> PlatformConfig:
    """The PlatformConfig of the settings' YAML file, with the settings' data directory."""
    path = settings.config_file()
    raw = read_yaml(path) if path else {}
    cfg = PlatformConfig.model_validate({k: v for k, v in raw.items() if k in PLATFORM_KEYS})
    return cfg.model_copy(update={"data_dir": str(settings.data_dir)})


def reader_roots(cfg: PlatformConfig, source: str, settings: Settings) -> list[SourceRoot]:
    """The source's roots with the platform's MANO folder (`mano_model_dir`: $OPENEGO_MANO_DIR, else
    the YAML key) and hand model (`model_dir`) passed to the readers that use them; a root's own
    option wins."""
    out = []
    for r in cfg.sources.get(source, []):
        opts: dict[str, Any] = dict(r.options)
        if r.reader in MANO_READERS and settings.mano_dir is not None and "mano_model_dir" not in opts:
            opts["mano_model_dir"] = str(settings.mano_dir)
        if r.reader in DETECTION_READERS and "model_path" not in opts:
            opts["model_path"] = str(model_path(settings.model_dir))
        out.append(r.model_copy(update={"options": opts}))
    return out


class OpenEgoResource(ConfigurableResource):
    """The platform's settings (orchestration.settings.Settings) as a resource.

    `config_path` and `data_dir` override $OPENEGO_CONFIG and $OPENEGO_DATA_DIR; `sources_json`
    (a JSON {source: [{reader, root, options}]}) replaces the sources, so the CLI can run one-off
    ingests through the same assets.
    """

    config_path: str | None = None
    data_dir: str | None = None
    sources_json: str | None = None
    # Above this fraction of a source's recordings quarantined, its ingest fails and publishes
    # nothing. None: the setting (OPENEGO_MAX_QUARANTINE_FRACTION, default 0.5).
    max_quarantine_fraction: float | None = None
    # Re-read every shard of the run even where its manifest says nothing changed.
    force: bool = False
    # Keys of shards `openego ingest` found unchanged and ran in no run (runner.plan_shards): the
    # ingest asset lists them in its metadata beside the run's own skipped shards.
    unchanged_shards: list[str] = []

    def settings(self) -> Settings:
        return Settings.load(config=self.config_path, data_dir=self.data_dir)

    def quarantine_limit(self) -> float | None:
        """The fraction above which an ingest fails (None: no limit, a YAML `null`)."""
        if self.max_quarantine_fraction is None:
            return self.settings().max_quarantine_fraction
        return self.max_quarantine_fraction

    def config_file(self) -> str | None:
        """The YAML file the source roots come from, for error messages."""
        path = self.settings().config_file()
        return str(path) if path else None

    def platform_config(self) -> PlatformConfig:
        cfg = load_platform_config(self.settings())
        if self.sources_json:
            raw = json.loads(self.sources_json)
            srcs = {k: [SourceRoot.model_validate(r) for r in v] for k, v in raw.items()}
            cfg = cfg.model_copy(update={"sources": srcs})
        return cfg

    def reader_roots(self, source: str) -> list[SourceRoot]:
        """The roots the readers get: the config's, with the MANO and hand-model folders filled in."""
        return reader_roots(self.platform_config(), source, self.settings())

    @property
    def data_path(self) -> Path:
        return Path(self.platform_config().data_dir)
