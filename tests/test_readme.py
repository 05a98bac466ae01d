"""The README's commands, run as written against a demo-like warehouse.

Every ```bash block of README.md is taken apart into commands and run with bash in a folder laid
out like the repository after `make demo`: `.venv` (this interpreter's environment, whose bin/
is first on PATH, as in an activated venv) and `data/demo` (a warehouse built here). Only the
placeholders are substituted: the port (a free loopback one instead of 8000), `<clip_id>` and
`<key-id>` (taken from the previous commands' answers, as a reader would). `dagster dev` is
checked with `dagster definitions validate` on the same code location and environment. The
answers are checked, so a wrong command, flag, table or column fails here; the last tests feed
deliberately wrong commands through the same checks to show they fail.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import duckdb
import httpx
import numpy as np
import pyarrow as pa
import pytest
import yaml

from bench.server import free_port
from bench.warehouse_gen import build_api_warehouse
from openego_assets import warehouse
from schemas.tables import EVALUATION_METRICS

REPO = Path(__file__).resolve().parent.parent
README = (REPO / "README.md").read_text()
VENV_BIN = Path(sys.prefix) / "bin"


def bash_blocks(text: str) -> list[list[str]]:
    """Each ```bash block (also indented inside a list item) as its logical lines (\\ joined)."""
    blocks = []
    for m in re.finditer(r"^( *)```bash\n(.*?)^\1```", text, re.M | re.S):
        indent = len(m.group(1))
        lines = [ln[indent:] if ln[:indent].strip() == "" else ln for ln in m.group(2).splitlines()]
        joined = re.sub(r"\\\n\s*", "", "\n".join(lines))
        blocks.append(
            [ln.strip() for ln in joined.splitlines() if ln.strip() and not ln.strip().startswith("#")]
        )
    return blocks


BLOCKS = bash_blocks(README)
COMMANDS = [c for b in BLOCKS for c in b]


def block_with(needle: str) -> list[str]:
    found = [b for b in BLOCKS if any(needle in c for c in b)]
    assert len(found) == 1, f"expected one ```bash block of README.md with {needle!r}, found {len(found)}"
    return found[0]


def command_with(needle: str) -> str:
    found = [c for c in COMMANDS if needle in c]
    assert len(found) == 1, f"expected one README command with {needle!r}, found {found}"
    return found[0]


# What a README command may start with, and the test that runs it.
HANDLED = {
    "make demo": "test_make_targets_and_the_duckdb_command",
    "make test": "test_make_targets_and_the_duckdb_command",
    "DAGSTER_HOME=": "test_dagster_dev_line_loads_the_code_location",
    "duckdb data/demo/openego.duckdb -c": "test_duckdb_and_sql_commands / test_evaluation_metrics_command",
    ".venv/bin/duckdb data/demo/openego.duckdb -c": "the same, spelled with the venv's path",
    ".venv/bin/openego sql ": "test_duckdb_and_sql_commands",
    "KEY=$(.venv/bin/openego keys create": "test_api_commands",
    ".venv/bin/openego serve ": "test_api_commands",
    "curl ": "test_api_commands",
    ".venv/bin/openego keys list": "test_api_commands",
}


def test_every_readme_command_is_run_by_a_test():
    assert len(BLOCKS) >= 5, "README.md lost its ```bash blocks?"
    unhandled = [c for c in COMMANDS if not any(c.startswith(p) for p in HANDLED)]
    assert not unhandled, f"README commands no test runs (add them to tests/test_readme.py): {unhandled}"


# --- the demo-like folder -------------------------------------------------------------------------


def duckdb_cli() -> str:
    found = shutil.which("duckdb", path=f"{VENV_BIN}{os.pathsep}{os.environ.get('PATH', '')}")
    assert found, "no `duckdb` command: `make setup` installs it (duckdb-cli in the dev extra)"
    return found


def _env(work: Path, **extra: str) -> dict[str, str]:
    path = os.pathsep.join([str(VENV_BIN), os.environ.get("PATH", "")])
    return os.environ | {"PATH": path, "COLUMNS": "400", "NO_COLOR": "1", "PWD": str(work)} | extra


def sh(work: Path, command: str, timeout: float = 180, **env: str) -> subprocess.CompletedProcess:
    """One README command through bash, in the demo folder; it must succeed."""
    p = subprocess.run(
        ["bash", "-c", "set -euo pipefail\n" + command],
        cwd=work,
        env=_env(work, **env),
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    assert p.returncode == 0, f"README command failed ({p.returncode}): {command}\n{p.stdout}\n{p.stderr}"
    return p


METRICS = [
    ("policy-demo", 8, 0.021, 0.034, 0.18, 40, None, None),
    ("constant_position", 8, 0.025, 0.041, 0.22, 40, None, None),
    ("policy-demo", 8, 0.019, 0.030, 0.16, 12, "hocap", None),
]


@pytest.fixture(scope="module")
def demo(tmp_path_factory) -> Path:
    """<work>/.venv -> this environment, <work>/data/demo: recordings of five sources + metrics."""
    work = tmp_path_factory.mktemp("readme")
    data = work / "data" / "demo"
    build_api_warehouse(data)
    rows = [dict(zip(EVALUATION_METRICS.names, r, strict=True)) for r in METRICS]
    warehouse.write_partition(
        data, "evaluation_metrics", None, pa.Table.from_pylist(rows, EVALUATION_METRICS)
    )
    warehouse.refresh_catalog(data)
    (work / ".venv").symlink_to(sys.prefix, target_is_directory=True)
    return work


def _query(work: Path, sql: str) -> list[tuple]:
    con = duckdb.connect(str(work / "data" / "demo" / "openego.duckdb"), read_only=True)
    try:
        return con.execute(sql).fetchall()
    finally:
        con.close()


# --- make, duckdb, sql ----------------------------------------------------------------------------


def test_make_targets_and_the_duckdb_command():
    makefile = (REPO / "Makefile").read_text()
    targets = set(re.findall(r"^([\w.-]+):", makefile, re.M))
    for c in COMMANDS:
        if c.startswith("make "):
            assert set(c.split()[1:]) <= targets, f"README runs `{c}` but the Makefile has {sorted(targets)}"
    # `make demo` goes through setup, which installs the dev extra: the duckdb command comes with it.
    dry = subprocess.run(["make", "-n", "-B", "demo"], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert dry.returncode == 0, dry.stderr
    assert "pip install -q -e '.[dev]'" in dry.stdout and "openego demo" in dry.stdout
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    pin = next(d for d in project["dependencies"] if d.startswith("duckdb=="))
    cli = [d for d in project["optional-dependencies"]["dev"] if d.startswith("duckdb-cli")]
    assert cli == ["duckdb-cli" + pin.removeprefix("duckdb")], f"duckdb-cli must match {pin}: {cli}"
    version = subprocess.run([duckdb_cli(), "--version"], capture_output=True, text=True, timeout=30)
    assert version.stdout.startswith(f"v{duckdb.__version__} "), (version.stdout, duckdb.__version__)


def check_duckdb_and_sql(work: Path, block: list[str]) -> None:
    cli, sql = block
    out = sh(work, cli).stdout
    expected = _query(work, "select source, count(*), sum(num_frames) from recordings group by 1")
    assert len(expected) == 5
    for source, n, frames in expected:
        row = next((ln for ln in out.splitlines() if f" {source} " in ln), None)
        assert row is not None and f" {n} " in row and f" {frames} " in row, (source, out)
    out = sh(work, sql).stdout
    cups = _query(work, "select recording_id, label from primitives where label ilike '%cup%' limit 5")
    assert cups, "the demo-like warehouse should have a cup"
    assert "recording_id" in out and "label" in out
    for rid, label in cups:
        assert rid in out and label in out, (rid, label, out)


def test_duckdb_and_sql_commands(demo):
    block = block_with(".venv/bin/openego sql ")
    assert block[0].startswith(
        ("duckdb data/demo/openego.duckdb -c", ".venv/bin/duckdb data/demo/openego.duckdb -c")
    )
    check_duckdb_and_sql(demo, block)


def check_evaluation_metrics(work: Path, command: str) -> None:
    out = sh(work, command).stdout
    lines = [ln for ln in out.splitlines() if "policy-demo" in ln or "constant_position" in ln]
    assert len(lines) == 2 and "hocap" not in out, out  # overall rows only
    assert "constant_position" in lines[0] and "policy-demo" in lines[1]  # ordered by model_id
    for col in ("model_id", "horizon", "aed", "fed", "dtw", "n_windows", "source"):
        assert col in out


def test_evaluation_metrics_command(demo):
    check_evaluation_metrics(demo, command_with("from evaluation_metrics"))


# --- Python ---------------------------------------------------------------------------------------


def python_snippet() -> str:
    blocks = re.findall(r"^( *)```python\n(.*?)^\1```", README, re.M | re.S)
    assert len(blocks) == 1, "expected one ```python block in README.md"
    indent, body = blocks[0]
    return "\n".join(ln[len(indent) :] for ln in body.splitlines())


def test_python_snippet(demo, monkeypatch):
    import polars as pl

    monkeypatch.chdir(demo)
    ns: dict = {}
    exec(compile(python_snippet(), "README.md (python)", "exec"), ns)
    clips, frames, hands = ns["clips"], ns["frames"], ns["hands"]
    assert isinstance(clips, pl.DataFrame) and len(clips) > 0
    assert set(clips["actor"].to_list()) == {"right_hand"}
    assert isinstance(frames, pa.Table) and set(frames["recording_id"].to_pylist()) <= {
        r for (r,) in _query(demo, "select recording_id from recordings where source = 'hocap'")
    }
    (n,) = _query(demo, "select count(*) from hand_frames where recording_id = 'hocap/demo_0000'")[0]
    assert hands.right_joints.shape == (n, 21, 3) and hands.right_joints.dtype == np.float32
    assert np.isnan(hands.right_joints[~hands.right_visible]).all()
    assert np.isfinite(hands.right_joints[hands.right_visible]).all() and hands.right_visible.any()


def test_yaml_reader_settings_are_a_valid_platform_config():
    from schemas.records import PlatformConfig

    blocks = re.findall(r"^```yaml\n(.*?)^```", README, re.M | re.S)
    assert len(blocks) == 1
    cfg = PlatformConfig(data_dir="data/demo", **yaml.safe_load(blocks[0]))
    assert set(cfg.sources) == {"egodex", "holoassist", "hoi4d", "hot3d", "hocap"}


# --- Dagster --------------------------------------------------------------------------------------


def test_dagster_dev_line_loads_the_code_location(demo):
    line = command_with("/dagster dev ")
    assert line.startswith("DAGSTER_HOME=$PWD/data/demo/dagster_home OPENEGO_DATA_DIR=data/demo ")
    (demo / "data" / "demo" / "dagster_home").mkdir(exist_ok=True)  # the demo's Dagster instance
    # `dagster dev` serves forever; `definitions validate` loads the same code location.
    sh(demo, line.replace("/dagster dev ", "/dagster definitions validate "), timeout=300)


# --- the query API --------------------------------------------------------------------------------


def check_api(work: Path, block: list[str]) -> None:
    create, serve, clips, joints, keys = block
    assert create.startswith("KEY=$(") and serve.endswith("&")
    key = sh(work, create + '\nprintf "%s" "$KEY"').stdout.splitlines()[-1]
    assert key.startswith("oek_"), key
    port = free_port()
    assert "--port" not in serve  # the README uses the default port, 8000; here a free one
    server = subprocess.Popen(
        ["bash", "-c", "exec " + serve.removesuffix("&").strip() + f" --port {port}"],
        cwd=work,
        env=_env(work),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    url = f"http://127.0.0.1:{port}"

    def local(command: str) -> str:
        assert "http://127.0.0.1:8000" in command, command
        return command.replace("http://127.0.0.1:8000", url)

    try:
        deadline = time.monotonic() + 120
        while True:
            assert server.poll() is None, f"`{serve}` exited: {server.stderr.read().decode()[-2000:]}"
            try:
                if httpx.get(f"{url}/healthz", timeout=2).status_code == 200:
                    break
            except httpx.TransportError:
                pass
            assert time.monotonic() < deadline, "the server did not start"
            time.sleep(0.2)
        answer = json.loads(sh(work, local(clips), KEY=key).stdout)
        assert isinstance(answer, dict) and "items" in answer, answer
        items = answer["items"]
        assert items and {i["actor"] for i in items} == {"right_hand"}, answer
        assert {i["source"] for i in items} <= {"hocap", "captaincook4d", "holoassist"}
        assert "withheld" in answer
        clip_id = items[0]["clip_id"]
        assert "<clip_id>" in joints
        (work / "clip.arrow").unlink(missing_ok=True)
        sh(work, local(joints).replace("<clip_id>", clip_id), KEY=key)
        body = (work / "clip.arrow").read_bytes()
        try:
            table = pa.ipc.open_stream(body).read_all()
        except pa.ArrowInvalid as e:
            raise AssertionError(f"clip.arrow is not an Arrow IPC stream ({e}): {body[:200]!r}") from None
        assert table.num_rows > 0 and "right_joints" in table.column_names
        listing, revoke = (c.strip() for c in keys.split(";"))
        out = sh(work, listing).stdout
        key_id = next(ln.split("\t")[0] for ln in out.splitlines() if "\talice\t" in ln and "active" in ln)
        assert "<key-id>" in revoke
        sh(work, revoke.replace("<key-id>", key_id))
        assert httpx.get(f"{url}/v1/clips", headers={"X-API-Key": key}).status_code == 401
    finally:
        server.terminate()
        server.wait(timeout=30)


def test_api_commands(demo):
    check_api(demo, block_with("openego serve"))


# --- the checks have teeth ------------------------------------------------------------------------


@pytest.mark.parametrize(
    "old,new",
    [
        ("--grant hocap", "--grants hocap"),  # a flag that does not exist
        ("actor=right_hand", "actor=right"),  # a bad filter: 422
        ("/joints", "/frames"),  # a wrong path: 404, no Arrow stream
    ],
)
def test_a_wrong_api_command_fails(demo, old, new):
    block = [c.replace(old, new) for c in block_with("openego serve")]
    assert block != block_with("openego serve")
    with pytest.raises(AssertionError):
        check_api(demo, block)


@pytest.mark.parametrize(
    "old,new",
    [
        ("from recordings", "from recording"),  # no such view
        ("sum(num_frames)", "sum(frames)"),  # no such column
        ("openego sql", "openego query"),  # no such command
    ],
)
def test_a_wrong_sql_command_fails(demo, old, new):
    block = [c.replace(old, new) for c in block_with(".venv/bin/openego sql ")]
    assert block != block_with(".venv/bin/openego sql ")
    with pytest.raises(AssertionError):
        check_duckdb_and_sql(demo, block)
