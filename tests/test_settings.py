"""orchestration.settings: one settings object (arguments > environment > YAML > defaults), its
values passed down to the readers, and the layering rules it makes possible."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest
import yaml

from openego_assets.detection.model import MODEL_FILENAME
from orchestration.resources import (
    OpenEgoResource,
    load_platform_config,
    reader_roots,
    save_platform_config,
)
from orchestration.settings import Settings
from schemas.records import DEFAULT_DATA_DIR, PlatformConfig, SourceRoot

REPO = Path(__file__).resolve().parent.parent
DOMAIN = ("openego_assets", "schemas", "training")
PRODUCT = (*DOMAIN, "orchestration", "api")


def _py_files(*packages: str) -> list[Path]:
    return [p for pkg in packages for p in sorted((REPO / pkg).rglob("*.py"))]


def test_defaults_do_not_depend_on_the_repository(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.delenv("OPENEGO_MODEL_DIR", raising=False)
    monkeypatch.chdir(tmp_path)
    s = Settings.load()
    assert s.data_dir == Path(DEFAULT_DATA_DIR) and s.config_file() is None
    assert s.model_dir == Path.home() / ".cache" / "openego" / "models"
    assert REPO not in s.model_dir.parents
    assert s.mano_dir is None and s.max_quarantine_fraction == 0.5
    assert s.api_settings().data_dir == Path(DEFAULT_DATA_DIR)


def test_arguments_over_environment_over_yaml(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    cfg = tmp_path / "openego.yaml"
    cfg.write_text(
        yaml.safe_dump(
            {
                "data_dir": str(tmp_path / "from-yaml"),
                "model_dir": str(tmp_path / "models-yaml"),
                "mano_model_dir": str(tmp_path / "mano-yaml"),
                "max_quarantine_fraction": 0.2,
                "api": {"port": 9001, "rate_per_s": 3},
                "sources": {},
            }
        )
    )
    monkeypatch.setenv("OPENEGO_CONFIG", str(cfg))
    monkeypatch.delenv("OPENEGO_MODEL_DIR", raising=False)
    s = Settings.load()
    assert s.data_dir == tmp_path / "from-yaml" and s.model_dir == tmp_path / "models-yaml"
    assert s.mano_dir == tmp_path / "mano-yaml" and s.max_quarantine_fraction == 0.2
    api = s.api_settings()
    assert api.port == 9001 and api.rate_per_s == 3 and api.data_dir == tmp_path / "from-yaml"

    monkeypatch.setenv("OPENEGO_MANO_DIR", str(tmp_path / "mano-env"))
    monkeypatch.setenv("OPENEGO_MAX_QUARANTINE_FRACTION", "0.7")
    monkeypatch.setenv("OPENEGO_API_PORT", "9002")
    monkeypatch.setenv("OPENEGO_DATA_DIR", str(tmp_path / "from-env"))
    s = Settings.load()
    assert s.mano_dir == tmp_path / "mano-env" and s.max_quarantine_fraction == 0.7
    assert s.data_dir == tmp_path / "from-env"
    assert s.api_settings().port == 9002 and s.api_settings().rate_per_s == 3
    assert s.api_settings(port=9003).port == 9003  # a command-line option wins

    s = Settings.load(data_dir=tmp_path / "arg")
    assert s.data_dir == tmp_path / "arg" and s.api_settings().data_dir == tmp_path / "arg"


def test_the_data_dirs_yaml_is_the_default_config(tmp_path: Path) -> None:
    (tmp_path / "openego.yaml").write_text("max_quarantine_fraction: null\nsources: {}\n")
    s = Settings.load(data_dir=tmp_path)
    assert s.config_file() == tmp_path / "openego.yaml" and s.max_quarantine_fraction is None
    assert OpenEgoResource(data_dir=str(tmp_path)).quarantine_limit() is None
    assert OpenEgoResource(data_dir=str(tmp_path), max_quarantine_fraction=0.3).quarantine_limit() == 0.3


def test_saving_the_platform_config_keeps_the_files_other_settings(tmp_path: Path) -> None:
    path = tmp_path / "openego.yaml"
    path.write_text("mano_model_dir: /models/mano\napi: {port: 8100}\nmodel_dir: /m\n")
    cfg = load_platform_config(Settings.load(config=path, data_dir=tmp_path))
    assert cfg.mano_model_dir == "/models/mano"
    save_platform_config(cfg.model_copy(update={"split_seed": 3}), path)  # what `openego ingest` does
    raw = yaml.safe_load(path.read_text())
    assert raw["api"] == {"port": 8100} and raw["model_dir"] == "/m"
    assert raw["mano_model_dir"] == "/models/mano" and raw["split_seed"] == 3
    assert OpenEgoResource(config_path=str(path)).platform_config().data_dir == str(tmp_path)


def test_configured_mano_and_model_dirs_reach_the_readers_unless_a_root_overrides(tmp_path: Path) -> None:
    cfg = PlatformConfig(
        sources={
            "hoi4d": [
                SourceRoot(reader="hoi4d", root="/a"),
                SourceRoot(reader="hoi4d", root="/b", options={"mano_model_dir": "/own"}),
            ],
            "hocap": [SourceRoot(reader="hocap", root="/c")],
            "captaincook4d": [SourceRoot(reader="captaincook4d", root="/d")],
            "egodex": [SourceRoot(reader="egodex", root="/e")],
        }
    )
    s = Settings.load(mano_dir=tmp_path / "mano", model_dir=tmp_path / "models", data_dir=tmp_path)
    a, b = reader_roots(cfg, "hoi4d", s)
    assert a.options["mano_model_dir"] == str(tmp_path / "mano") and b.options["mano_model_dir"] == "/own"
    assert a.options["model_path"] == str(tmp_path / "models" / MODEL_FILENAME)
    (c,) = reader_roots(cfg, "hocap", s)
    assert c.options == {"mano_model_dir": str(tmp_path / "mano")}
    (d,) = reader_roots(cfg, "captaincook4d", s)
    assert d.options == {"model_path": str(tmp_path / "models" / MODEL_FILENAME)}
    (e,) = reader_roots(cfg, "egodex", s)
    assert e.options == {}
    assert cfg.sources["hoi4d"][0].options == {}  # the config itself is not changed
    (none,) = reader_roots(cfg, "hocap", Settings.load(data_dir=tmp_path))
    assert "mano_model_dir" not in none.options


def test_a_configured_mano_dir_without_the_files_fails_the_ingest(tmp_path: Path) -> None:
    from openego_assets.ingest import IngestError, check_roots

    (tmp_path / "root").mkdir()
    cfg = PlatformConfig(sources={"hocap": [SourceRoot(reader="hocap", root=str(tmp_path / "root"))]})
    roots = reader_roots(cfg, "hocap", Settings.load(data_dir=tmp_path, mano_dir=tmp_path / "nomano"))
    with pytest.raises(IngestError, match="mano_model_dir"):
        check_roots("hocap", roots)


def test_domain_code_reads_no_environment() -> None:
    # torch's distributed variables, Hugging Face's offline flags and the AWS SDK's own AWS_*
    # credentials/endpoint (openego_assets/storage.py) are not our settings.
    allowed = {"WORLD_SIZE", "RANK", "LOCAL_RANK", "HF_HUB_OFFLINE", "TRANSFORMERS_OFFLINE", "AWS_"}
    bad = []
    for p in _py_files(*DOMAIN):
        for n, line in enumerate(p.read_text().splitlines(), 1):
            if re.search(r"os\.environ|os\.getenv|getenv\(", line) and not any(a in line for a in allowed):
                bad.append(f"{p.relative_to(REPO)}:{n}: {line.strip()}")
    assert not bad, bad
    assert "OPENEGO_" not in "".join(
        line for p in _py_files(*DOMAIN) for line in p.read_text().splitlines() if "environ" in line
    )


def test_orchestration_reads_the_environment_only_through_settings() -> None:
    bad = []
    for p in _py_files("orchestration", "api"):
        for n, line in enumerate(p.read_text().splitlines(), 1):
            # Dagster's own variables (its home; its planned-events switch, runner.py) are not settings.
            dagster_own = "DAGSTER_HOME" in line or "PLANNED_EVENTS_ENV" in line
            if re.search(r"os\.environ(\.get|\[)|os\.getenv", line) and not dagster_own:
                bad.append(f"{p.relative_to(REPO)}:{n}: {line.strip()}")
    assert not bad, bad


def test_the_default_data_dir_is_written_once() -> None:
    hits = [
        f"{p.relative_to(REPO)}:{n}"
        for p in _py_files(*PRODUCT)
        for n, line in enumerate(p.read_text().splitlines(), 1)
        if re.search(r"""["']data/demo["']""", line)
    ]
    assert len(hits) == 1 and hits[0].startswith("schemas/records.py:"), hits


def _imports(path: Path) -> set[str]:
    mods: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            mods |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            mods.add(node.module)
    return mods


@pytest.mark.parametrize("package", ["api", "training", "openego_assets", "schemas"])
def test_lower_layers_never_import_orchestration(package: str) -> None:
    bad = {
        str(p.relative_to(REPO)): sorted(m for m in _imports(p) if m.split(".")[0] == "orchestration")
        for p in _py_files(package)
    }
    assert not {k: v for k, v in bad.items() if v}


def test_the_command_line_is_its_own_module() -> None:
    assert not (REPO / "api" / "cli.py").exists() and not (REPO / "training" / "cli.py").exists()
    pyproject = (REPO / "pyproject.toml").read_text()
    assert 'openego = "orchestration.cli:app"' in pyproject
    from orchestration.cli import app

    names = {c.name or c.callback.__name__ for c in app.registered_commands if c.callback} | {
        g.name for g in app.registered_groups
    }
    assert {"demo", "ingest", "sql", "train", "evaluate", "serve", "keys", "roots", "samples"} <= names
