"""The ingest job through Dagster's Celery executor, for real: a Redis broker and two Celery worker
processes on loopback (started with deploy/celery.yaml, as a deployment starts them), sharing one
Dagster instance with the test; the runs' steps execute in the workers and write the same warehouse
rows as an in-process materialization of the same partitions."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
from dagster import DagsterEventType, DagsterInstance, execute_job
from dagster._core.definitions.reconstruct import ReconstructableRepository
from services import redis_server, stop

from openego_assets import warehouse
from orchestration.definitions import defs, ingest_job
from orchestration.distributed import INGEST_CELERY_JOB
from orchestration.resources import save_platform_config
from schemas.records import PlatformConfig, SourceRoot
from schemas.sources import SOURCE_IDS

REPO = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent
RUN_TIMEOUT_S = 240
TABLES = ("recordings", "hand_frames", "primitives", "quarantine", "splits", "license_manifest")
WORKERS = ("openego-w1", "openego-w2")


def _source_of(key: str) -> str:
    # A partition key is a source id, or a source's shard ("<source>-<shard>").
    return next(s for s in SOURCE_IDS if key == s or key.startswith(f"{s}-"))


def demo_partitions(n_sources: int = 2) -> list[str]:
    """Every partition key of the `n_sources` sources with the fewest keys, read from the job's own
    partitions definition (one per source, or source x shard)."""
    keys = defs.resolve_job_def(ingest_job.name).partitions_def.get_partition_keys()
    by_source: dict[str, list[str]] = {}
    for k in keys:
        by_source.setdefault(_source_of(k), []).append(k)
    chosen = sorted(by_source, key=lambda s: (len(by_source[s]), s))[:n_sources]
    return [k for s in chosen for k in by_source[s]]


def _rows(data_dir: Path, table: str) -> list[str]:
    """The table's rows as sorted reprs (NaN == NaN there), minus the wall-clock column."""
    t = warehouse.read_table(data_dir, table)
    rows = [{k: v for k, v in r.items() if k != "quarantined_at"} for r in t.to_pylist()]
    return sorted(map(repr, rows))


def _resource_config(cfg_path: Path, data_dir: Path) -> dict:
    return {"resources": {"openego": {"config": {"config_path": str(cfg_path), "data_dir": str(data_dir)}}}}


@pytest.fixture()
def sample_config(tmp_path):
    from openego_assets.samples.openego_release import write_samples

    root = tmp_path / "release"
    write_samples(root, seed=3, num_recordings=1, duration_s=2.0, video=False)
    cfg = PlatformConfig(
        data_dir=str(tmp_path / "unused"),
        sources={s: [SourceRoot(reader="openego_release", root=str(root))] for s in SOURCE_IDS},
    )
    return save_platform_config(cfg, tmp_path / "openego.yaml")


def _start_worker(name: str, env: dict, log: Path) -> subprocess.Popen:
    with log.open("wb") as out:
        return subprocess.Popen(
            [str(BIN / "dagster-celery"), "worker", "start", "-A", "dagster_celery.app"]
            + ["-y", str(REPO / "deploy" / "celery.yaml"), "-n", name, "-l", "INFO"]
            + ["--", "--pool=solo", "--without-gossip", "--without-mingle", "--without-heartbeat"],
            cwd=REPO,
            env=env,
            stdout=out,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )


def _wait_for_workers(app, names: tuple[str, ...], procs, logs) -> None:
    deadline = time.monotonic() + 120
    seen: set[str] = set()
    while time.monotonic() < deadline:
        for p, log in zip(procs, logs, strict=True):
            if p.poll() is not None:
                raise RuntimeError(f"celery worker exited with {p.returncode}:\n{log.read_text()}")
        replies = app.control.ping(timeout=1.0) or []
        seen = {host.split("@")[0] for reply in replies for host in reply}
        if set(names) <= seen:
            return
    raise TimeoutError(f"celery workers {names} not up after 120 s (saw {seen}):\n{logs[0].read_text()}")


def test_ingest_job_runs_through_two_celery_workers(tmp_path, sample_config, monkeypatch):
    from dagster_celery.make_app import make_app

    home = tmp_path / "dagster_home"
    home.mkdir()
    (home / "dagster.yaml").write_text("telemetry:\n  enabled: false\n")
    partitions = demo_partitions()
    assert partitions, "the ingest job has no partitions"
    procs: list[subprocess.Popen] = []
    with redis_server(tmp_path) as redis_url:
        broker, backend = f"{redis_url}/0", f"{redis_url}/1"
        # The executor reads the settings in this process; the workers read deploy/celery.yaml.
        monkeypatch.setenv("OPENEGO_CELERY_BROKER_URL", broker)
        monkeypatch.setenv("OPENEGO_CELERY_BACKEND_URL", backend)
        monkeypatch.setenv("DAGSTER_HOME", str(home))
        env = {
            **os.environ,
            "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]),
            "PATH": f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}",
        }
        logs = [tmp_path / f"{n}.log" for n in WORKERS]
        try:
            for name, log in zip(WORKERS, logs, strict=True):
                procs.append(_start_worker(name, env, log))
            app = make_app({"broker": broker, "backend": backend, "include": [], "config_source": None})
            _wait_for_workers(app, WORKERS, procs, logs)

            data_dir = tmp_path / "celery_wh"
            recon = ReconstructableRepository.for_module(
                "orchestration.definitions", "defs", working_directory=str(REPO)
            ).get_reconstructable_job(INGEST_CELERY_JOB)
            run_config = _resource_config(sample_config, data_dir)

            def run(key: str):
                with DagsterInstance.get() as instance:
                    result = execute_job(
                        recon, instance, run_config=run_config, tags={"dagster/partition": key}
                    )
                    return key, result.success, result.run_id

            # Two runs at a time, so both workers get steps while the other is busy.
            with ThreadPoolExecutor(max_workers=2) as pool:
                outcomes = list(pool.map(run, partitions, timeout=RUN_TIMEOUT_S))
        finally:
            for p in procs:
                stop(p)
        worker_logs = "\n".join(log.read_text(errors="replace")[-3000:] for log in logs)

    assert all(ok for _, ok, _ in outcomes), (outcomes, worker_logs)
    with DagsterInstance.get() as instance:
        hosts, step_pids = set(), set()
        for _, _, run_id in outcomes:
            for rec in instance.all_logs(run_id):
                ev = rec.dagster_event
                if ev is None:
                    continue
                if ev.event_type == DagsterEventType.ENGINE_EVENT and "in celery worker" in (
                    ev.message or ""
                ):
                    hosts.add(str(ev.event_specific_data.metadata["Celery worker"].value).split("@")[0])
                if ev.event_type == DagsterEventType.STEP_START:
                    step_pids.add(ev.pid)
        assert hosts == set(WORKERS), f"steps ran on {hosts}, expected both workers {WORKERS}"
        assert step_pids and os.getpid() not in step_pids

    # The same partitions in-process (the demo's job) give the same rows.
    ref_dir = tmp_path / "inprocess_wh"
    job = defs.resolve_job_def(ingest_job.name)
    with DagsterInstance.ephemeral() as inst:
        for key in partitions:
            assert job.execute_in_process(
                partition_key=key, instance=inst, run_config=_resource_config(sample_config, ref_dir)
            ).success
    assert len(_rows(data_dir, "hand_frames")) > 0
    sources = {_source_of(k) for k in partitions}
    assert {r["source"] for r in warehouse.read_table(data_dir, "recordings").to_pylist()} == sources
    for table in TABLES:
        assert _rows(data_dir, table) == _rows(ref_dir, table), table
