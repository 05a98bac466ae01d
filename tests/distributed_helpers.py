"""Real servers for the distributed tests, started on loopback on a free port and always stopped:
Redis (Debian's redis-server) and PostgreSQL (Debian's postgresql, /usr/lib/postgresql/*/bin).

A missing binary FAILS the test with what to install (`.ci/run` installs them); never a skip.
"""

from __future__ import annotations

import glob
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import pytest

START_TIMEOUT_S = 60.0
STOP_TIMEOUT_S = 15.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def need_binary(name: str, *, search: str | None = None, package: str) -> str:
    """The path of `name` (on PATH, else the first match of the glob `search`), or a test failure."""
    found = shutil.which(name) or next(iter(sorted(glob.glob(search or ""), reverse=True)), None)
    if not found:
        pytest.fail(
            f"`{name}` is not installed: these tests need a real {package} server "
            f"(apt-get install -y {package}; .ci/run installs it)",
            pytrace=False,
        )
    return found


def wait_until(ready: Callable[[], bool], what: str, proc: subprocess.Popen, log: Path) -> None:
    """Poll `ready` until it holds; fail with the server's log if it exits or takes too long."""
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"{what} exited with {proc.returncode}:\n{log.read_text(errors='replace')}")
        try:
            if ready():
                return
        except Exception:
            pass
        time.sleep(0.2)
    raise TimeoutError(f"{what} not ready after {START_TIMEOUT_S}s:\n{log.read_text(errors='replace')}")


def stop(proc: subprocess.Popen, sig: int = signal.SIGTERM) -> None:
    """Signal the process's whole session (it was started with start_new_session), then kill it."""
    if proc.poll() is not None:
        return
    try:
        os.killpg(proc.pid, sig)
        proc.wait(timeout=STOP_TIMEOUT_S)
    except (subprocess.TimeoutExpired, ProcessLookupError):
        pass
    finally:
        if proc.poll() is None:
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            proc.wait(timeout=STOP_TIMEOUT_S)


@contextmanager
def redis_server(tmp_dir: Path) -> Iterator[str]:
    """A throwaway Redis on 127.0.0.1 (no persistence); yields its URL prefix redis://127.0.0.1:<port>."""
    import redis

    binary = need_binary("redis-server", package="redis-server")
    port = free_port()
    log = tmp_dir / "redis.log"
    with log.open("wb") as out:
        proc = subprocess.Popen(
            [binary, "--port", str(port), "--bind", "127.0.0.1", "--save", "", "--appendonly", "no"]
            + ["--dir", str(tmp_dir)],
            stdout=out,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    try:
        client = redis.Redis(host="127.0.0.1", port=port, socket_timeout=2, socket_connect_timeout=2)
        wait_until(lambda: bool(client.ping()), "redis-server", proc, log)
        yield f"redis://127.0.0.1:{port}"
    finally:
        stop(proc)


@dataclass(frozen=True)
class Postgres:
    host: str
    port: int
    user: str
    db_name: str

    def connect(self):
        import psycopg2

        return psycopg2.connect(
            host=self.host, port=self.port, user=self.user, dbname=self.db_name, connect_timeout=5
        )


def _as_server_user(argv: list[str]) -> list[str]:
    """PostgreSQL refuses to run as root: as root, run it as the `postgres` user (the Debian
    package creates it), else as ourselves."""
    if os.geteuid() != 0:
        return argv
    runuser = need_binary("runuser", package="util-linux")
    return [runuser, "-u", "postgres", "--", *argv]


@contextmanager
def postgres_server(db_name: str = "openego_dagster") -> Iterator[Postgres]:
    """initdb into a fresh folder, start `postgres` on 127.0.0.1:<free port> (socket in the same
    folder, fsync off: throwaway data), create `db_name`; everything removed afterwards."""
    initdb = need_binary("initdb", search="/usr/lib/postgresql/*/bin/initdb", package="postgresql")
    postgres = str(Path(initdb).with_name("postgres"))
    # Not pytest's tmp_path: its parents are root-only, and the server runs as `postgres`.
    base = Path(tempfile.mkdtemp(prefix="openego-pg-"))
    data, log = base / "data", base / "postgres.log"
    proc = None
    try:
        if os.geteuid() == 0:
            import pwd

            pw = pwd.getpwnam("postgres")
            os.chown(base, pw.pw_uid, pw.pw_gid)
        user = "dagster"
        subprocess.run(
            _as_server_user([initdb, "-D", str(data), "-U", user, "-A", "trust", "-E", "UTF8", "--no-sync"]),
            check=True,
            capture_output=True,
            timeout=120,
        )
        port = free_port()
        with log.open("wb") as out:
            proc = subprocess.Popen(
                _as_server_user(
                    [postgres, "-D", str(data), "-p", str(port), "-h", "127.0.0.1", "-k", str(base)]
                    + ["-F", "-c", "max_connections=100"]
                ),
                stdout=out,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
        admin = Postgres("127.0.0.1", port, user, "postgres")

        def accepting() -> bool:
            admin.connect().close()
            return True

        wait_until(accepting, "postgres", proc, log)
        con = admin.connect()
        con.autocommit = True
        with con.cursor() as cur:
            cur.execute(f'CREATE DATABASE "{db_name}"')
        con.close()
        yield Postgres("127.0.0.1", port, user, db_name)
    finally:
        if proc is not None:
            stop(proc, signal.SIGINT)  # SIGINT: PostgreSQL's fast shutdown (SIGTERM waits for clients)
        shutil.rmtree(base, ignore_errors=True)


# The demo's partitions and warehouse, shared by the distributed tests.

TABLES = ("recordings", "hand_frames", "primitives", "quarantine", "splits", "license_manifest")


def source_of(key: str) -> str:
    """A partition key's source: the key is a source id, or one of its shards ("<source>-<shard>")."""
    from schemas.sources import SOURCE_IDS

    found = next((s for s in SOURCE_IDS if key == s or key.startswith(f"{s}-")), None)
    if found is None:
        raise ValueError(f"partition key {key!r} names no source")
    return found


def demo_partitions(n_sources: int = 2) -> list[str]:
    """Every partition key of the `n_sources` sources with the fewest keys, read from the ingest
    job's own partitions definition (so it holds for one partition per source and for shards)."""
    from orchestration.definitions import defs, ingest_job

    keys = defs.resolve_job_def(ingest_job.name).partitions_def.get_partition_keys()
    by_source: dict[str, list[str]] = {}
    for k in keys:
        by_source.setdefault(source_of(k), []).append(k)
    chosen = sorted(by_source, key=lambda s: (len(by_source[s]), s))[:n_sources]
    return [k for s in chosen for k in by_source[s]]


def release_config(tmp_path: Path) -> Path:
    """A small release sample (one short demo per benchmark) as every source's root; the config file."""
    from openego_assets.samples.openego_release import write_samples
    from orchestration.resources import save_platform_config
    from schemas.records import PlatformConfig, SourceRoot
    from schemas.sources import SOURCE_IDS

    root = tmp_path / "release"
    write_samples(root, seed=3, num_recordings=1, duration_s=2.0, video=False)
    cfg = PlatformConfig(
        data_dir=str(tmp_path / "unused"),
        sources={s: [SourceRoot(reader="openego_release", root=str(root))] for s in SOURCE_IDS},
    )
    return save_platform_config(cfg, tmp_path / "openego.yaml")


def resource_config(cfg_path: Path, data_dir: Path) -> dict:
    """Run config pointing the `openego` resource at a config file and a warehouse."""
    return {"resources": {"openego": {"config": {"config_path": str(cfg_path), "data_dir": str(data_dir)}}}}


def table_rows(data_dir: Path, table: str) -> list[str]:
    """A warehouse table's rows as sorted reprs (NaN equals NaN there), minus the wall-clock column."""
    from openego_assets import warehouse

    t = warehouse.read_table(data_dir, table)
    rows = [{k: v for k, v in r.items() if k != "quarantined_at"} for r in t.to_pylist()]
    return sorted(map(repr, rows))


@dataclass(frozen=True)
class RunOutcome:
    partition: str
    run_id: str
    success: bool
    launcher_pid: int


def run_partitions(
    mode: str,
    job_name: str,
    partitions: list[str],
    config_file: Path,
    data_dir: Path,
    env: dict[str, str],
    *,
    at_once: int = 2,
    timeout_s: float = 300.0,
) -> list[RunOutcome]:
    """One run per partition, each launched by its own `tests/run_partition.py` process, `at_once`
    at a time; a launcher past `timeout_s` is killed and fails the test with its output."""
    script = Path(__file__).with_name("run_partition.py")
    repo = script.parent.parent
    outcomes: list[RunOutcome] = []
    for i in range(0, len(partitions), at_once):
        batch = partitions[i : i + at_once]
        procs = [
            subprocess.Popen(
                [sys.executable, str(script), mode, job_name, key, str(config_file), str(data_dir)],
                cwd=repo,
                env=env,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
                start_new_session=True,
            )
            for key in batch
        ]
        try:
            deadline = time.monotonic() + timeout_s
            for key, p in zip(batch, procs, strict=True):
                try:
                    out, err = p.communicate(timeout=max(1.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    pytest.fail(f"the run of {job_name} for {key} took over {timeout_s} s", pytrace=False)
                if p.returncode != 0:
                    pytest.fail(f"launching {job_name} for {key} failed ({p.returncode}):\n{err[-4000:]}")
                last = json.loads(out.strip().splitlines()[-1])
                outcomes.append(RunOutcome(key, last["run_id"], last["success"], p.pid))
        finally:
            for p in procs:
                stop(p)
    return outcomes


def launcher_env(**extra: str) -> dict[str, str]:
    """This environment with the checkout on PYTHONPATH and the venv's commands on PATH."""
    repo, venv_bin = str(Path(__file__).resolve().parent.parent), str(Path(sys.executable).parent)
    env = {**os.environ, **extra}
    env["PYTHONPATH"] = os.pathsep.join(p for p in (repo, os.environ.get("PYTHONPATH")) if p)
    env["PATH"] = os.pathsep.join(p for p in (venv_bin, os.environ.get("PATH")) if p)
    return env
