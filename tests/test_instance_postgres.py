"""Dagster's instance storage in PostgreSQL, for real: a server started by the test (Debian's
postgresql), the deployment's own deploy/dagster.yaml pointed at it by its DAGSTER_POSTGRES_* env,
and the demo's ingest job materialized through it by two processes at the same time."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from dagster import DagsterEventType, DagsterInstance, DagsterRunStatus
from distributed_helpers import (
    demo_partitions,
    launcher_env,
    postgres_server,
    release_config,
    run_partitions,
    source_of,
    table_rows,
)

from orchestration.definitions import ingest_job

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture()
def postgres_home(tmp_path, monkeypatch):
    """DAGSTER_HOME holding deploy/dagster.yaml, its env pointing at a fresh PostgreSQL database
    whose Dagster tables are created once by `dagster instance migrate`, as docker-compose's
    dagster-migrate service does (two first users at once would race to create them)."""
    with postgres_server() as pg:
        home = tmp_path / "dagster_home"
        home.mkdir()
        shutil.copy(REPO / "deploy" / "dagster.yaml", home / "dagster.yaml")
        env = {
            "DAGSTER_HOME": str(home),
            "DAGSTER_POSTGRES_USER": pg.user,
            "DAGSTER_POSTGRES_PASSWORD": "unused-trust-auth",
            "DAGSTER_POSTGRES_HOST": pg.host,
            "DAGSTER_POSTGRES_PORT": str(pg.port),
            "DAGSTER_POSTGRES_DB": pg.db_name,
        }
        for k, v in env.items():
            monkeypatch.setenv(k, v)
        migrate = subprocess.run(
            [str(Path(sys.executable).parent / "dagster"), "instance", "migrate"],
            env=launcher_env(),
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert migrate.returncode == 0, migrate.stdout + migrate.stderr
        yield pg


def test_demo_materializes_through_a_postgres_instance_with_two_runs_at_once(tmp_path, postgres_home):
    from dagster_postgres import PostgresEventLogStorage, PostgresRunStorage

    pg = postgres_home
    cfg, data_dir = release_config(tmp_path), tmp_path / "wh"
    partitions = demo_partitions(2)
    assert len(partitions) >= 2
    outcomes = run_partitions("in_process", ingest_job.name, partitions, cfg, data_dir, launcher_env())
    assert all(o.success for o in outcomes), outcomes
    run_ids = [o.run_id for o in outcomes]

    with DagsterInstance.get() as instance:
        assert isinstance(instance.run_storage, PostgresRunStorage)
        assert isinstance(instance.event_log_storage, PostgresEventLogStorage)
        records = {r.dagster_run.run_id: r for r in instance.get_run_records()}
        assert set(records) == set(run_ids)
        assert all(r.dagster_run.status == DagsterRunStatus.SUCCESS for r in records.values())
        # The first two runs overlapped in time: they really ran at once against the database.
        first, second = sorted((records[r] for r in run_ids[:2]), key=lambda r: r.start_time)
        assert second.start_time < first.end_time, "the two runs did not overlap"
        for o in outcomes:
            mats = {
                e.dagster_event.asset_key.to_user_string()
                for e in instance.all_logs(o.run_id, of_type=DagsterEventType.ASSET_MATERIALIZATION)
            }
            assert {"raw_recordings", "hand_frames", "primitives", "splits"} <= mats, o.partition

    # The events are rows of the Postgres database itself.
    con = pg.connect()
    try:
        with con.cursor() as cur:
            cur.execute("select run_id, status from runs")
            assert dict(cur.fetchall()) == {r: "SUCCESS" for r in run_ids}
            cur.execute(
                "select run_id, count(*) from event_logs"
                " where dagster_event_type = 'ASSET_MATERIALIZATION' group by run_id"
            )
            per_run = dict(cur.fetchall())
            assert set(per_run) == set(run_ids) and min(per_run.values()) >= 5, per_run
    finally:
        con.close()

    sources = {source_of(k) for k in partitions}
    assert len(table_rows(data_dir, "recordings")) == len(sources)
    assert table_rows(data_dir, "hand_frames")
