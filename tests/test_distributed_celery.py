"""The ingest job through Dagster's Celery executor, for real: a Redis broker and two Celery worker
processes on loopback (started with deploy/celery.yaml, as a deployment starts them), sharing one
Dagster instance with the test; the runs' steps execute in the workers and write the same warehouse
rows as an in-process materialization of the same partitions."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from dagster import DagsterEventType, DagsterInstance
from distributed_helpers import (
    TABLES,
    demo_partitions,
    launcher_env,
    redis_server,
    release_config,
    resource_config,
    run_partitions,
    source_of,
    stop,
    table_rows,
)

from openego_assets import warehouse
from orchestration.definitions import defs, ingest_job
from orchestration.distributed import INGEST_CELERY_JOB

REPO = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent
WORKERS = ("openego-w1", "openego-w2")


@pytest.fixture()
def sample_config(tmp_path):
    return release_config(tmp_path)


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
        with DagsterInstance.get() as instance:  # its storage created once, before the workers share it
            instance.get_runs(limit=1)
        env = launcher_env()
        logs = [tmp_path / f"{n}.log" for n in WORKERS]
        try:
            for name, log in zip(WORKERS, logs, strict=True):
                procs.append(_start_worker(name, env, log))
            app = make_app({"broker": broker, "backend": backend, "include": [], "config_source": None})
            _wait_for_workers(app, WORKERS, procs, logs)

            data_dir = tmp_path / "celery_wh"
            # Each run launched by its own process, two at once, so both workers get steps while
            # the other is busy.
            outcomes = run_partitions(
                "execute_job", INGEST_CELERY_JOB, partitions, sample_config, data_dir, env
            )
        finally:
            for p in procs:
                stop(p)
        worker_logs = "\n".join(log.read_text(errors="replace")[-3000:] for log in logs)

    assert all(o.success for o in outcomes), (outcomes, worker_logs)
    with DagsterInstance.get() as instance:
        hosts, step_pids = set(), set()
        for o in outcomes:
            for rec in instance.all_logs(o.run_id):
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
        launchers = {os.getpid()} | {o.launcher_pid for o in outcomes}
        assert step_pids and not step_pids & launchers, "a step ran in the launching process"

    # The same partitions in-process (the demo's job) give the same rows.
    ref_dir = tmp_path / "inprocess_wh"
    job = defs.resolve_job_def(ingest_job.name)
    with DagsterInstance.ephemeral() as inst:
        for key in partitions:
            assert job.execute_in_process(
                partition_key=key, instance=inst, run_config=resource_config(sample_config, ref_dir)
            ).success
    assert len(table_rows(data_dir, "hand_frames")) > 0
    sources = {source_of(k) for k in partitions}
    assert {r["source"] for r in warehouse.read_table(data_dir, "recordings").to_pylist()} == sources
    for table in TABLES:
        assert table_rows(data_dir, table) == table_rows(ref_dir, table), table
