"""Materialize the assets in-process (what `openego demo` and `openego ingest` do), on a
persistent Dagster instance under <data-dir>/dagster_home so the UI shows the runs afterwards."""

from __future__ import annotations

import math
import multiprocessing
import os
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

from dagster import DagsterExecutionInterruptedError, DagsterInstance, materialize

from openego_assets import warehouse
from orchestration.assets.ingestion import INGESTION_ASSETS
from orchestration.partitions import (
    MAX_SHARDS_PER_RUN,
    POOLS_OF_SOURCES,
    parse_partition_key,
    partition_key,
    partition_keys,
)
from orchestration.resources import CONFIG_FILE, OpenEgoResource

DAGSTER_YAML = """# Local instance for the demo; docker-compose.yml uses Postgres instead (deploy/dagster.yaml).
telemetry:
  enabled: false
"""


def dagster_home(data_dir: str | Path) -> Path:
    return (Path(data_dir) / "dagster_home").resolve()


def local_instance(data_dir: str | Path) -> DagsterInstance:
    """A persistent instance in <data-dir>/dagster_home (unless DAGSTER_HOME is already set)."""
    import fcntl

    home = Path(os.environ.get("DAGSTER_HOME") or dagster_home(data_dir))
    home.mkdir(parents=True, exist_ok=True)
    # Two `openego ingest` runs starting at once must not both create the instance's SQLite
    # schema (one fails with a constraint error): the first creates it under a lock.
    fd = os.open(home / ".init.lock", os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        if not (home / "dagster.yaml").exists():
            tmp = home / f".dagster.yaml.tmp-{os.getpid()}"
            tmp.write_text(DAGSTER_YAML)
            os.replace(tmp, home / "dagster.yaml")
        os.environ["DAGSTER_HOME"] = str(home)
        instance = DagsterInstance.get()
        instance.get_runs(limit=1)  # opens (and on first use creates) the run and event storage
        instance.event_log_storage.get_latest_materialization_events([])
    finally:
        os.close(fd)
    return instance


PLANNED_EVENTS_ENV = "DAGSTER_EMIT_PARTITION_SUBSET_IN_PLANNED_EVENTS"


@contextmanager
def planned_events_per_run() -> Iterator[None]:
    """While a run is created: one "planned" event per asset and range run instead of one per
    asset and partition (a 32-shard run: 7 events, not 224), Dagster's own switch, unless the
    environment sets it. Its cost: a failed run's partitions are not marked failed in the UI (the
    run is, and `openego ingest` reports it)."""
    if PLANNED_EVENTS_ENV in os.environ:
        yield
        return
    os.environ[PLANNED_EVENTS_ENV] = "1"
    try:
        yield
    finally:
        os.environ.pop(PLANNED_EVENTS_ENV, None)


class MaterializationFailed(RuntimeError):
    """A source's (or the training's) materialization failed; `cause` is the one-line reason."""

    def __init__(self, source: str, cause: str, published: list[str] | None = None):
        self.source, self.cause, self.published = source, cause, list(published or [])
        super().__init__(f"materializing {source} failed: {cause}")


class Interrupted(KeyboardInterrupt):
    """SIGINT/SIGTERM stopped the run; the sources in `published` were published before it."""

    def __init__(self, source: str, published: list[str]):
        self.source, self.published = source, list(published)
        super().__init__(f"interrupted while materializing {source}")


def break_cycles(exc: BaseException) -> BaseException:
    """Cut any loop in the __cause__/__context__ chain (Dagster re-raises a user error whose
    context's cause is the error itself; a traceback printer that follows the chain never ends)."""
    seen: set[int] = set()
    e: BaseException | None = exc
    while e is not None:
        seen.add(id(e))
        nxt = e.__cause__ if e.__cause__ is not None else (None if e.__suppress_context__ else e.__context__)
        if nxt is not None and id(nxt) in seen:
            e.__cause__ = None
            e.__context__ = None
            break
        e = nxt
    return exc


def root_cause(exc: BaseException) -> BaseException:
    """The user's error inside Dagster's wrappers (the innermost non-Dagster exception)."""
    break_cycles(exc)
    best: BaseException = exc
    e: BaseException | None = exc
    while e is not None:
        if not type(e).__module__.startswith("dagster"):
            best = e
            break
        e = e.__cause__ or e.__context__
    user = getattr(best, "user_exception", None)
    return user if isinstance(user, BaseException) else best


def shard_runs(source: str, shards: Iterable[int] | None = None, workers: int = 1) -> list[list[str]]:
    """A source's shard keys cut into runs: contiguous ranges of at most MAX_SHARDS_PER_RUN (the
    backfill policy's), and at least `workers` of them so that each worker has one."""
    keys = partition_keys(source)
    if shards is not None:
        wanted = set(shards)
        keys = [k for k in keys if parse_partition_key(k)[1] in wanted]
    if not keys:
        return []
    n_runs = max(math.ceil(len(keys) / MAX_SHARDS_PER_RUN), min(max(workers, 1), len(keys)))
    size = math.ceil(len(keys) / n_runs)
    # A run is a key range, so split only where the wanted keys are contiguous in the definition.
    runs: list[list[str]] = []
    all_keys = partition_keys(source)
    for key in keys:
        if runs and len(runs[-1]) < size and all_keys.index(key) == all_keys.index(runs[-1][-1]) + 1:
            runs[-1].append(key)
        else:
            runs.append([key])
    return runs


# Unchanged shards between two changed ones that still go into the changed ones' run (and are
# skipped there: ~7 Dagster events, ~0.1 s each) rather than splitting it: a run of its own costs
# ~60 events and 2-3 s (profiled at 200k frames).
RUN_GAP_SHARDS = 12


@dataclass
class ShardPlan:
    """The shards a command runs, and those it found unchanged (manifest digest as at their last
    publish: the run would skip them) and leaves out of its runs."""

    run: list[int]
    unchanged: list[int] = field(default_factory=list)


def plan_shards(
    data_dir: str | Path, source: str, resource: OpenEgoResource, *, force: bool = False
) -> ShardPlan | None:
    """Which shards of `source` to run: those that hold recordings now (by discovery: ids only,
    nothing read) or held some at their last ingest (they have a manifest), less (unless `force`)
    those whose manifest is unchanged: the same check `ingest.ingest_shard` makes, here before any
    run is created, since every partition of a run costs Dagster events whether or not it has
    data (the demo's EgoDex fills 8 of 128 shards). Unchanged shards between changed ones within
    RUN_GAP_SHARDS stay in the run; when nothing changed the first shard is run alone so that the
    command still leaves a materialization saying what it skipped. None: discovery failed (every
    shard is run and the runs report the error as they always did)."""
    from openego_assets import ingest, shards

    try:
        roots = resource.reader_roots(source)
        found = ingest.by_shard(source, ingest.discover(source, roots))
        manifests = warehouse.warehouse_dir(data_dir) / "_manifests" / f"source={source}"
        had = {int(d.name.split("=")[1]) for d in manifests.glob("shard=*")} if manifests.exists() else set()
        wanted = sorted(
            {k for k, refs in found.items() if refs} | {k for k in had if k < shards.shard_count(source)}
        )
        if force:
            return ShardPlan(wanted)
        changed = [
            k
            for k in wanted
            if (warehouse.read_manifest(data_dir, source, k) or {}).get("digest")
            != ingest.shard_manifest(source, k, found[k], roots)["digest"]
        ]
    except Exception:  # noqa: BLE001 - the run will raise it, with its step and message
        return None
    return plan_of(wanted, changed)


def plan_of(wanted: list[int], changed: list[int]) -> ShardPlan:
    """The plan for these shards with data of which `changed` changed (see `plan_shards`)."""
    if not changed:
        return ShardPlan(wanted[:1], wanted[1:])
    run = set(changed)
    for a, b in zip(changed, changed[1:], strict=False):
        if b - a - 1 <= RUN_GAP_SHARDS:
            run.update(k for k in wanted if a < k < b)
    return ShardPlan(sorted(run), [k for k in wanted if k not in run])


def _run_tags(source: str, keys: list[str]) -> dict[str, str]:
    tags = {"openego/source": source, "openego/pool": POOLS_OF_SOURCES.get(source, "pose")}
    if len(keys) == 1:
        return tags
    return {
        **tags,
        "dagster/asset_partition_range_start": keys[0],
        "dagster/asset_partition_range_end": keys[-1],
    }


def _materialize_run(
    data_dir: str,
    source: str,
    keys: list[str],
    max_quarantine_fraction: float | None,
    log_level: str,
    raise_on_error: bool,
    force: bool,
    unchanged: list[str] | None = None,
    instance: DagsterInstance | None = None,
) -> bool:
    """One Dagster run of the ingestion assets over `keys` (one shard, or a range of one source);
    `unchanged`: keys the command found unchanged and runs nowhere (recorded in the metadata)."""
    resource = OpenEgoResource(
        config_path=str(Path(data_dir) / CONFIG_FILE),
        data_dir=str(data_dir),
        max_quarantine_fraction=max_quarantine_fraction,
        force=force,
        unchanged_shards=list(unchanged or []),
    )
    with planned_events_per_run():
        result = materialize(
            INGESTION_ASSETS,
            partition_key=keys[0] if len(keys) == 1 else None,
            resources={"openego": resource},
            instance=instance or local_instance(data_dir),
            raise_on_error=raise_on_error,
            tags=_run_tags(source, keys),
            run_config={"loggers": {"console": {"config": {"log_level": log_level}}}},
        )
    return result.success


def _plan(
    data_dir: Path,
    source: str,
    shards: Iterable[int] | None,
    max_quarantine_fraction: float | None,
    force: bool,
) -> tuple[list[int] | None, list[str]]:
    """(the shards to run, the keys found unchanged and not run): those asked for exactly, else
    `plan_shards` (None: every shard)."""
    if shards is not None:
        return list(shards), []
    resource = OpenEgoResource(
        config_path=str(data_dir / CONFIG_FILE),
        data_dir=str(data_dir),
        max_quarantine_fraction=max_quarantine_fraction,
    )
    plan = plan_shards(data_dir, source, resource, force=force)
    if plan is None:
        return None, []
    return plan.run, [partition_key(source, k) for k in plan.unchanged]


def _run_in_worker(*args) -> tuple[bool, str | None]:
    """`_materialize_run` in a worker process: the outcome and a one-line cause, never an exception
    that cannot be pickled."""
    try:
        return _materialize_run(*args), None
    except BaseException as e:  # noqa: BLE001 - reported to the parent, which raises
        cause = root_cause(e)
        if isinstance(cause, KeyboardInterrupt):
            return False, "interrupted"
        return False, _one_line(cause)


def materialize_sources(
    data_dir: str | Path,
    sources: Iterable[str],
    *,
    instance: DagsterInstance | None = None,
    on_source: Callable[[str], None] | None = None,
    on_published: Callable[[str], None] | None = None,
    raise_on_error: bool = True,
    log_level: str = "WARNING",
    max_quarantine_fraction: float | None = None,
    shards: Iterable[int] | None = None,
    workers: int = 1,
    detection_workers: int = 1,
    force: bool = False,
) -> dict[str, bool]:
    """Run the ingestion assets over every shard of each source (or the shards `shards`); the
    config is <data-dir>/openego.yaml.

    A source's shards run as key-range runs (`shard_runs`). With `workers` 1 they run one after
    another in this process; with more, in that many worker processes (each run one Dagster run on
    the same instance), at most `detection_workers` of them at once for the sources whose reader
    runs hand detection (the `detection` pool; the rest are `pose`).

    With raise_on_error, the first failing source raises MaterializationFailed (its cause one line,
    the original error chained, never a cycle) and SIGINT/SIGTERM raise Interrupted; both name the
    sources published before. `max_quarantine_fraction` None: the setting's."""
    data_dir = Path(data_dir)
    instance = instance or local_instance(data_dir)
    out: dict[str, bool] = {}
    published: list[str] = []
    sources = list(sources)
    shard_list = list(shards) if shards is not None else None
    plans = {s: _plan(data_dir, s, shard_list, max_quarantine_fraction, force) for s in sources}
    # A single run in all (a re-ingest with one changed shard, or none) runs here: no worker
    # process to spawn and import Dagster into.
    if workers > 1 and sum(len(shard_runs(s, plans[s][0], workers)) for s in sources) > 1:
        return _materialize_parallel(
            data_dir,
            sources,
            on_source=on_source,
            on_published=on_published,
            raise_on_error=raise_on_error,
            log_level=log_level,
            max_quarantine_fraction=max_quarantine_fraction,
            shards=shards,
            workers=workers,
            detection_workers=detection_workers,
            force=force,
            plans=plans,
        )
    for source in sources:
        if on_source:
            on_source(source)
        ok = True
        wanted, unchanged = plans[source]
        for keys in shard_runs(source, wanted):
            try:
                ok = _materialize_run(
                    str(data_dir),
                    source,
                    keys,
                    max_quarantine_fraction,
                    log_level,
                    raise_on_error,
                    force,
                    unchanged,
                    instance,
                )
            except (KeyboardInterrupt, DagsterExecutionInterruptedError) as e:
                break_cycles(e)
                raise Interrupted(source, published) from None
            except Exception as e:
                cause = root_cause(e)
                if isinstance(cause, KeyboardInterrupt):
                    raise Interrupted(source, published) from None
                raise MaterializationFailed(source, _one_line(cause), published) from cause
            if not ok:
                break
        out[source] = ok
        if ok:
            published.append(source)
            if on_published:
                on_published(source)
        elif raise_on_error:
            raise MaterializationFailed(source, "the run failed; see it in the Dagster UI", published)
    return out


def _materialize_parallel(
    data_dir: Path,
    sources: list[str],
    *,
    on_source: Callable[[str], None] | None,
    on_published: Callable[[str], None] | None,
    raise_on_error: bool,
    log_level: str,
    max_quarantine_fraction: float | None,
    shards: Iterable[int] | None,
    workers: int,
    detection_workers: int,
    force: bool,
    plans: dict[str, tuple[list[int] | None, list[str]]],
) -> dict[str, bool]:
    """`materialize_sources` with the runs in worker processes: one pool per concurrency pool."""
    ctx = multiprocessing.get_context("spawn")  # a fresh interpreter: no forked Dagster state
    sizes = {"pose": workers, "detection": max(1, min(workers, detection_workers))}
    pools = {name: ProcessPoolExecutor(max_workers=n, mp_context=ctx) for name, n in sizes.items()}
    futures: dict[str, list[Future]] = {}
    out: dict[str, bool] = {}
    published: list[str] = []
    try:
        for source in sources:
            if on_source:
                on_source(source)
            pool = pools[POOLS_OF_SOURCES.get(source, "pose")]
            wanted, unchanged = plans[source]
            futures[source] = [
                pool.submit(
                    _run_in_worker,
                    str(data_dir),
                    source,
                    keys,
                    max_quarantine_fraction,
                    log_level,
                    raise_on_error,
                    force,
                    unchanged,
                )
                for keys in shard_runs(source, wanted, workers)
            ]
        failed: tuple[str, str] | None = None
        for source in sources:
            outcomes = [f.result() for f in futures[source]]
            out[source] = all(ok for ok, _ in outcomes)
            if out[source]:
                published.append(source)
                if on_published:
                    on_published(source)
            elif failed is None:
                failed = (source, next((c for ok, c in outcomes if c), "the run failed; see the Dagster UI"))
    except KeyboardInterrupt:
        for pool in pools.values():
            pool.shutdown(wait=False, cancel_futures=True)
        raise Interrupted(
            sources[len(published)] if len(published) < len(sources) else "", published
        ) from None
    finally:
        for pool in pools.values():
            pool.shutdown(wait=True, cancel_futures=True)
    if failed is not None and raise_on_error:
        if failed[1] == "interrupted":
            raise Interrupted(failed[0], published)
        raise MaterializationFailed(failed[0], failed[1], [s for s in published if s != failed[0]])
    return out


def _one_line(e: BaseException) -> str:
    text = " ".join(str(e).split()) or type(e).__name__
    return text if type(e).__name__ in ("IngestError",) else f"{type(e).__name__}: {text}"
