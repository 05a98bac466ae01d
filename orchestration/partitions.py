"""Partitions of the ingestion assets: one static key per real (source, shard) pair ("egodex-017").

Static keys rather than a MultiPartitionsDefinition: the sources have different shard counts, and a
source x shard grid would hold 128 keys for every source, most of them empty. 141 keys in all, far
below Dagster's practical limits; one source's keys are contiguous, so a backfill over a source is a
key range.
"""

from dagster import BackfillPolicy, StaticPartitionsDefinition

from openego_assets.shards import SHARD_COUNTS, parse_partition_key, partition_key, partition_keys

__all__ = [
    "POOLS_OF_SOURCES",
    "SHARD_COUNTS",
    "parse_partition_key",
    "partition_key",
    "partition_keys",
    "shard_backfill",
    "shard_partitions",
]

shard_partitions = StaticPartitionsDefinition(partition_keys())

# A backfill over a source runs its shards in runs of up to 32 (EgoDex: 4 runs, not 128 processes);
# each run reads its shards one after another, a failed run leaves the others' shards published.
MAX_SHARDS_PER_RUN = 32
shard_backfill = BackfillPolicy.multi_run(max_partitions_per_run=MAX_SHARDS_PER_RUN)

# Concurrency pools: the readers of these sources run MediaPipe hand detection (CPU/GPU heavy, one
# model per process), the others only parse poses. Runs carry the pool as the tag `openego/pool`
# (deploy/dagster.yaml limits them); training assets declare `pool="gpu"`.
POOLS_OF_SOURCES: dict[str, str] = {"captaincook4d": "detection", "hoi4d": "detection"}
