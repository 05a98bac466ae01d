"""The built wheel: SQL and every package inside, no tests; installed (not editable) into a fresh venv,
`openego` works from another directory and imports its own installed copy."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
TOP_LEVEL = ("orchestration", "openego_assets", "schemas", "api", "training", "sql")
COPY_IGNORE = shutil.ignore_patterns(
    ".git", ".venv", "data", ".cache", "build", "*.egg-info", "__pycache__", ".pytest_cache", ".ruff_cache"
)


def _run(cmd: list[str], **kw) -> subprocess.CompletedProcess:
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=600, **kw)
    assert p.returncode == 0, f"{' '.join(map(str, cmd))} failed ({p.returncode}):\n{p.stdout}\n{p.stderr}"
    return p


def _clean_env() -> dict[str, str]:
    """The environment without anything that would put the checkout on the path."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
    return env | {"COLUMNS": "400", "NO_COLOR": "1", "PYTHONNOUSERSITE": "1"}


def _packages_in_checkout() -> set[str]:
    return {
        ".".join(init.parent.relative_to(REPO).parts)
        for top in TOP_LEVEL
        for init in (REPO / top).rglob("__init__.py")
        if "__pycache__" not in init.parts
    }


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    import setuptools

    major = int(setuptools.__version__.split(".")[0])
    assert major >= 77, (
        f"setuptools {setuptools.__version__}: the build needs setuptools>=77 (the dev extra has it)"
    )
    # Built from a copy, so the build leaves no build/ or *.egg-info in the checkout.
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    shutil.copytree(REPO, src, ignore=COPY_IGNORE)
    _run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-w", str(tmp), "."],
        cwd=src,
    )
    (whl,) = tmp.glob("openego_platform-*.whl")
    return whl


def test_the_wheel_holds_the_sql_and_every_package_and_no_tests(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    assert "sql/views.sql" in names
    assert "sql/__init__.py" in names
    # The clip viewer's page is static files of the api package, served from the installed copy.
    for f in ("index.html", "viewer.js", "viewer.css"):
        assert f"api/static/viewer/{f}" in names
    missing = {p for p in _packages_in_checkout() if f"{p.replace('.', '/')}/__init__.py" not in names}
    assert not missing, f"packages not in the wheel: {sorted(missing)}"
    assert not [n for n in names if n.startswith(("tests/", "bench/"))]
    assert not [n for n in names if "fixtures" in n]


def test_installed_wheel_runs_openego_from_another_directory(wheel, tmp_path):
    venv = tmp_path / "v"
    python = shutil.which(f"python{sys.version_info.major}.{sys.version_info.minor}") or sys.executable
    _run([python, "-m", "venv", "--without-pip", str(venv)])
    vpy = venv / "bin" / "python"
    site = Path(
        _run([str(vpy), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"]).stdout.strip()
    )
    # The dependencies come from this interpreter's site-packages. A path listed in a .pth gets no
    # .pth processing of its own, so an editable install's finder there stays out.
    deps = {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]}
    (site / "_openego_test_deps.pth").write_text("".join(f"{d}\n" for d in sorted(deps)))
    _run([sys.executable, "-m", "pip", "--python", str(vpy), "install", "-q", "--no-deps", str(wheel)])

    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = _clean_env()
    where = _run(
        [str(vpy), "-c", "import openego_assets, sql; print(openego_assets.__file__); print(sql.__file__)"],
        cwd=elsewhere,
        env=env,
    ).stdout.split()
    for f in where:
        assert Path(f).resolve().is_relative_to(venv.resolve()), f"{f} is not the installed copy"

    openego = str(venv / "bin" / "openego")
    assert "ingest" in _run([openego, "--help"], cwd=elsewhere, env=env).stdout

    # A small warehouse (partitions only): `openego sql` builds the catalog from the shipped views.sql.
    data_dir = tmp_path / "wh"
    writer = (
        "import sys; from bench.warehouse_gen import write_warehouse; "
        "from openego_assets.samples.motion import generate_recording; "
        "recs = [generate_recording('hocap', f'demo_{i}', seed=i, duration_s=1.0, fps=10.0) for i in range(2)]; "
        "write_warehouse(sys.argv[1], recs)"
    )
    _run([sys.executable, "-c", writer, str(data_dir)], cwd=REPO)
    out = _run(
        [
            openego,
            "sql",
            "--data-dir",
            str(data_dir),
            "select count(*) as n, sum(num_frames) as f from recordings",
        ],
        cwd=elsewhere,
        env=env,
    ).stdout
    assert "2" in out and "20" in out
    assert (data_dir / "openego.duckdb").exists()
