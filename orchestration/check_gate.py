"""Which ingestion checks last failed at ERROR severity, per shard partition (or shard range of a
backfill run: "egodex-000..egodex-031").

The training assets refuse to run while any does (the data they would train on is known bad), and
`openego ingest` prints them after publishing.
"""

from __future__ import annotations

from dataclasses import dataclass

from dagster import AssetCheckEvaluation, AssetCheckKey, AssetCheckSeverity, DagsterInstance
from dagster._core.storage.asset_check_execution_record import AssetCheckExecutionRecordStatus

from orchestration.assets.ingestion import INGESTION_ASSETS

RANGE_START, RANGE_END = "dagster/asset_partition_range_start", "dagster/asset_partition_range_end"


def source_of(partition: str | None) -> str | None:
    """The source of a shard key ("egodex-017") or range ("egodex-000..egodex-031")."""
    if partition is None:
        return None
    source, _, shard = partition.split("..")[0].rpartition("-")
    return source if source and shard.isdigit() else partition


@dataclass(frozen=True)
class FailedCheck:
    asset: str
    check: str
    partition: str | None
    description: str

    def __str__(self) -> str:
        return f"{self.asset}.{self.check} [{self.partition}]: {self.description}"


def ingestion_check_keys() -> list[AssetCheckKey]:
    return sorted(
        {k for a in INGESTION_ASSETS for k in a.check_keys}, key=lambda k: (k.asset_key.path, k.name)
    )


def failed_error_checks(
    instance: DagsterInstance, partitions: list[str] | None = None, history: int = 500
) -> list[FailedCheck]:
    """The checks whose latest evaluation in a partition failed with ERROR severity."""
    out = []
    run_partition: dict[str, str | None] = {}

    def partition_of(rec) -> str | None:
        ev = rec.evaluation
        part = rec.partition if rec.partition is not None else getattr(ev, "partition", None)
        if part is not None:
            return part
        if rec.run_id not in run_partition:  # checks of a partitioned run carry it in the run's tags
            run = instance.get_run_by_id(rec.run_id)
            tags = run.tags if run else {}
            start, end = tags.get(RANGE_START), tags.get(RANGE_END)
            run_partition[rec.run_id] = tags.get("dagster/partition") or (
                f"{start}..{end}" if start and end else None
            )
        return run_partition[rec.run_id]

    done = {AssetCheckExecutionRecordStatus.SUCCEEDED, AssetCheckExecutionRecordStatus.FAILED}
    for key in ingestion_check_keys():
        latest: dict[str | None, AssetCheckEvaluation] = {}
        records = instance.event_log_storage.get_asset_check_execution_history(
            key, limit=history, status=done
        )
        for rec in records:  # newest first
            ev = rec.evaluation
            part = partition_of(rec)
            if ev is None or part in latest:
                continue
            latest[part] = ev
        for part, ev in sorted(latest.items(), key=lambda kv: str(kv[0])):
            if partitions is not None and part not in partitions and source_of(part) not in partitions:
                continue
            if not ev.passed and ev.severity == AssetCheckSeverity.ERROR:
                out.append(FailedCheck(key.asset_key.to_user_string(), key.name, part, ev.description or ""))
    return out
