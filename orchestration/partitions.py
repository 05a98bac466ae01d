from dagster import StaticPartitionsDefinition

from schemas.sources import SOURCE_IDS

# One partition per source. A source of hundreds of thousands of recordings is sharded inside its
# partition (part files), which keeps the partition count far below Dagster's practical limits.
source_partitions = StaticPartitionsDefinition(list(SOURCE_IDS))
