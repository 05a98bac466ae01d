"""Which shard of its source a recording belongs to: a stable hash of its id, a fixed count per source.

A shard is the unit of ingest: one step reads only the recordings of one (source, shard), publishes
only that shard's folders and keeps a manifest of the native files it read. A recording's shard is
computed from its `recording_id` (known at discovery, before any file is read), so a shard never has
to read another shard's recordings to find its own.

Counts are sized from the recording counts the sources publish, at no more than ~3,000 recordings a
shard (a failed shard re-reads at most that many, a new recording re-reads its shard only):

- egodex: 338k episodes (829 h)               -> 128 shards, ~2,640 a shard
- hoi4d: 4,000 videos (MANO fits are slow)    -> 4 shards, ~1,000 a shard
- hot3d: a few thousand Aria/Quest recordings -> 4 shards
- holoassist: 2,221 sessions                  -> 2 shards
- captaincook4d: 384 recordings, but 5.6M frames of hand detection -> 2 shards
- hocap: 64 videos                            -> 1 shard

The count in use is recorded in the warehouse (`warehouse/_shards.json`, see
`openego_assets.warehouse.check_shard_count`): changing a number here without re-sharding the
warehouse fails the next ingest loudly instead of leaving recordings in two shards.
"""

from __future__ import annotations

import hashlib

from schemas.sources import SOURCE_IDS

SHARD_COUNTS: dict[str, int] = {
    "captaincook4d": 2,
    "hoi4d": 4,
    "holoassist": 2,
    "egodex": 128,
    "hot3d": 4,
    "hocap": 1,
}
assert set(SHARD_COUNTS) == set(SOURCE_IDS), "every source needs a shard count"


def shard_count(source: str) -> int:
    """The fixed shard count of `source` (1 for a name that is not an OpenEgo source, e.g. in a bench)."""
    return SHARD_COUNTS.get(source, 1)


def id_hash(recording_id: str, person: bytes = b"") -> int:
    """A stable 64-bit hash of a recording id (blake2b, never Python's salted hash()); `person`
    makes hashes for another use independent of the shard's."""
    digest = hashlib.blake2b(
        recording_id.encode("utf-8", "surrogateescape"), digest_size=8, person=person
    ).digest()
    return int.from_bytes(digest, "big")


def shard_of(recording_id: str, count: int) -> int:
    """The shard of a recording: `id_hash` of its id modulo `count`."""
    return id_hash(recording_id) % count


def recording_shard(recording_id: str) -> int:
    """The shard of a recording under its source's count (the source is the id's prefix)."""
    return shard_of(recording_id, shard_count(recording_id.split("/", 1)[0]))


def partition_key(source: str, shard: int) -> str:
    """The Dagster partition key of a (source, shard) pair, e.g. "egodex-017"."""
    return f"{source}-{shard:03d}"


def parse_partition_key(key: str) -> tuple[str, int]:
    """ "egodex-017" -> ("egodex", 17); a ValueError names a key that is not one."""
    source, _, shard = key.rpartition("-")
    if source not in SHARD_COUNTS or not shard.isdigit() or int(shard) >= SHARD_COUNTS[source]:
        raise ValueError(f"{key!r} is not a shard partition key (<source>-<shard>, e.g. egodex-017)")
    return source, int(shard)


def partition_keys(source: str | None = None) -> list[str]:
    """Every (source, shard) key, in source order then shard order (one source's keys are contiguous)."""
    sources = [source] if source is not None else list(SOURCE_IDS)
    return [partition_key(s, k) for s in sources for k in range(SHARD_COUNTS[s])]
