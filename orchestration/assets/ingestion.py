"""One read pass per (source, shard) partition (`ingest_source`: recordings, hand frames,
primitives, quarantine as one multi-asset), then the license manifest and splits assets.

A run may hold a range of shards (a backfill under `shard_backfill`): each step then handles its
shards one after another, and a shard whose native files did not change is skipped without a read
(its key is listed under `skipped` in the materialization's metadata)."""

import hashlib
import json
import warnings
from collections import defaultdict
from dataclasses import dataclass
from typing import Any

import duckdb
import pyarrow as pa
import pyarrow.compute as pc
from dagster import (
    AssetCheckResult,
    AssetCheckSeverity,
    AssetCheckSpec,
    AssetExecutionContext,
    AssetKey,
    AssetSpec,
    BetaWarning,
    DataVersion,
    MaterializeResult,
    MetadataValue,
    asset,
    multi_asset,
)

from openego_assets import ingest, quality, warehouse
from openego_assets.annotation import report as primitive_report
from orchestration.assets.previews import preview_metadata
from orchestration.partitions import parse_partition_key, partition_key, shard_backfill, shard_partitions
from orchestration.resources import OpenEgoResource
from schemas.joints import NUM_JOINTS
from schemas.tables import TABLES

GROUP = "ingestion"
# BackfillPolicy is marked beta; the CLI must not print that warning on every ingest.
warnings.filterwarnings("ignore", category=BetaWarning, message=r".*backfill_policy.*")


def _md_table(rows: list[dict], limit: int = 10) -> MetadataValue:
    if not rows:
        return MetadataValue.md("_empty_")
    cols = list(rows[0])
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows[:limit]:
        lines.append("| " + " | ".join(str(r[c]) for c in cols) + " |")
    return MetadataValue.md("\n".join(lines))


def _check(
    name: str, outcome: quality.CheckOutcome, severity=AssetCheckSeverity.ERROR, asset_key=None
) -> AssetCheckResult:
    meta = {
        k: MetadataValue.json(v) if isinstance(v, (list, dict)) else v
        for k, v in outcome.metadata.items()
        if v is not None
    }
    return AssetCheckResult(
        check_name=name,
        asset_key=asset_key,
        passed=outcome.passed,
        severity=severity,
        description=outcome.description,
        metadata=meta,
    )


RAW_RECORDINGS, HAND_FRAMES, PRIMITIVES, QUARANTINE = (
    AssetKey("raw_recordings"),
    AssetKey("hand_frames"),
    AssetKey("primitives"),
    AssetKey("quarantine"),
)
PRIMITIVE_SCORES = AssetKey("primitive_scores")
# Checks whose failure at ERROR severity blocks the training assets (orchestration.training_assets).
INGESTION_CHECK_SPECS = [
    AssetCheckSpec(
        "recording_ids_well_formed",
        asset=RAW_RECORDINGS,
        description="recording_id = <source>/<native id>, unique",
    ),
    AssetCheckSpec(
        "quarantine_rate_below_limit",
        asset=QUARANTINE,
        description="at most max_quarantine_fraction of the recordings quarantined (above it the step "
        "fails and nothing is published)",
    ),
    AssetCheckSpec("visible_joints_finite", asset=HAND_FRAMES),
    AssetCheckSpec("visible_joints_in_front_of_camera", asset=HAND_FRAMES, description="z > 0"),
    AssetCheckSpec(
        "bone_lengths_stable", asset=HAND_FRAMES, description="bone lengths constant over a recording"
    ),
    AssetCheckSpec("primitives_inside_recording", asset=PRIMITIVES),
    # WARN: a heuristic verdict on the language, not broken data; it does not block training.
    AssetCheckSpec(
        "primitive_scores_within_thresholds",
        asset=PRIMITIVE_SCORES,
        description="shares of primitives whose actor and boundaries agree with the hands' motion, and "
        "their joints' coverage, above the thresholds of docs/primitives.md",
    ),
]


def _shards_by_source(context: AssetExecutionContext) -> dict[str, list[int]]:
    """The run's partitions (one key, or a backfill's range) as shards per source."""
    out: dict[str, list[int]] = defaultdict(list)
    for key in context.partition_keys:
        source, shard = parse_partition_key(key)
        out[source].append(shard)
    return dict(out)


def _digest(parts: list[str]) -> str:
    return hashlib.blake2b("|".join(parts).encode(), digest_size=16).hexdigest()


@dataclass
class _RunOutcome:
    """What one step did over its shards: the ingest results, and the rows of the shards it read."""

    results: list[ingest.StageResult]
    read: list[str]
    skipped: list[str]
    roots: list
    data_version: DataVersion


def _ingest_shards(context: AssetExecutionContext, openego: OpenEgoResource) -> _RunOutcome:
    cfg = openego.platform_config()
    results: list[ingest.StageResult] = []
    read: list[str] = []
    skipped: list[str] = []
    roots_all: list = []
    digests: list[str] = []
    for source, shard_list in _shards_by_source(context).items():
        roots = openego.reader_roots(source)
        roots_all += roots
        if not roots:
            context.log.warning(f"no roots configured for {source}: its partitions will be empty")
        count = 0

        def progress(rid: str, source: str = source) -> None:
            nonlocal count
            count += 1
            if count % 50 == 0:
                context.log.info(f"{source}: {count} recordings read (last {rid})")

        res = ingest.ingest_source(
            cfg.data_dir,
            source,
            roots,
            progress,
            config=cfg,
            max_quarantine_fraction=openego.quarantine_limit(),
            config_file=openego.config_file(),
            shards_wanted=shard_list,
            force=openego.force,
        )
        results.append(res)
        for k in sorted(res.shards):
            (skipped if res.shards[k] == "skipped" else read).append(partition_key(source, k))
            digests.append(f"{partition_key(source, k)}={res.digests[k]}")
    _refresh_catalog(cfg.data_dir, changed=bool(read))
    return _RunOutcome(results, read, skipped, roots_all, DataVersion(_digest(digests)))


def _of_source(t: pa.Table, source: str) -> pa.Table:
    return t.filter(pc.starts_with(t.column("recording_id"), f"{source}/")) if t.num_rows else t


def _previews(
    data_dir, results: list[ingest.StageResult], recs: pa.Table, stats: dict[str, dict], log
) -> dict:
    """A few overlay frames and the visibility/quarantine charts per source of the run (keys
    prefixed by the source when the run covers several); `stats`: the frame statistics per source."""
    out: dict[str, dict] = {"hand_frames": {}, "quarantine": {}}
    for r in results:
        got = preview_metadata(
            data_dir, r.source, _of_source(recs, r.source),
            stats.get(r.source) or quality.combine_frame_stats([], r.source),
            [q.reason for q in r.quarantined], log,
        )  # fmt: skip
        for asset_name, meta in got.items():
            out[asset_name].update(
                {(f"{r.source}_{k}" if len(results) > 1 else k): v for k, v in meta.items()}
            )
    return out


def _refresh_catalog(data_dir, *, changed: bool) -> None:
    """Rebuild the catalog's views when a step published something (or there is no catalog yet);
    a step that changed no file leaves the views as they are."""
    if changed or not warehouse.catalog_path(data_dir).exists():
        warehouse.refresh_catalog(data_dir)


def _read_shards(data_dir, table: str, keys: list[str], columns: list[str] | None = None):
    """The rows of the shards `keys` only (the checks look at what this run published)."""
    parts = []
    schema = TABLES[table]
    for key in keys:
        source, shard = parse_partition_key(key)
        if columns is None:
            parts.append(warehouse.read_table(data_dir, table, [source], shard=shard))
            continue
        for f in warehouse.table_files(data_dir, table, source, shard):  # only those columns decoded
            parts.append(warehouse.read_parquet(f, schema=schema, columns=columns))
    empty = pa.schema([schema.field(c) for c in columns]).empty_table() if columns else schema.empty_table()
    return pa.concat_tables(parts) if parts else empty


def _shard_frame_stats(data_dir, source: str, shard: int) -> dict:
    """The hand-frame statistics of one shard: from its manifest's parts (computed when the ingest
    wrote them), else (a warehouse written before parts kept them) from its rows read back."""
    manifest = warehouse.read_manifest(data_dir, source, shard) or {}
    parts = manifest.get("hand_frames_parts")
    if parts is not None and all(
        p.get("stats", {}).get("format") == quality.FRAME_STATS_FORMAT for p in parts
    ):
        return quality.combine_frame_stats([p["stats"] for p in parts])
    return quality.frame_stats(warehouse.read_table(data_dir, "hand_frames", [source], shard=shard), source)


def _frames_checks(
    data_dir, keys: list[str]
) -> tuple[dict, dict[str, quality.CheckOutcome], dict[str, dict]]:
    """The hand-frame checks and metadata over the shards `keys`, combined as over all of them
    (from the statistics each shard's manifest keeps per part: no frames are read back), and the
    statistics per source (the previews' visibility chart)."""
    shard_keys = [parse_partition_key(k) for k in keys]
    per_shard = [(source, _shard_frame_stats(data_dir, source, shard)) for source, shard in shard_keys]
    st = quality.combine_frame_stats([s for _, s in per_shard])
    by_source = {
        src: quality.combine_frame_stats([s for x, s in per_shard if x == src], src)
        for src in dict.fromkeys(x for x, _ in per_shard)
    }
    bones = [quality.bone_outcome(s) for _, s in per_shard if s["rows"]]  # each with its source's limit
    rows = st["rows"]
    joints = max(rows * NUM_JOINTS, 1)
    wrist_n = st["right_wrist_n"]
    meta = {
        "frames": rows,
        "recordings": st["recordings"],
        "left_visible_fraction": st["left_visible"] / joints if rows else 0.0,
        "right_visible_fraction": st["right_visible"] / joints if rows else 0.0,
        "frames_with_a_hand": st["frames_with_a_hand"] / rows if rows else 0.0,
        "right_wrist_mean_m": MetadataValue.json(
            [round(x / wrist_n, 4) for x in st["right_wrist_sum"]] if wrist_n else []
        ),
        "paths": MetadataValue.json(
            [str(warehouse.shard_dir(data_dir, "hand_frames", *k)) for k in shard_keys[:20]]
        ),
    }
    failing = [o for o in bones if not o.passed]
    worst = max(failing or bones, key=lambda o: o.metadata["worst_cv"], default=None)
    checks = {
        "finite": quality.finite_outcome(st["bad_joints"]),
        "in_front": quality.in_front_outcome(st),
        "bones": quality.CheckOutcome(not failing, worst.description, worst.metadata)
        if worst is not None
        else quality.CheckOutcome(True, "no frames", {"worst_cv": 0.0}),
    }
    return meta, checks, by_source


@multi_asset(
    name="ingest_source",
    partitions_def=shard_partitions,
    backfill_policy=shard_backfill,
    pool="ingest",
    specs=[
        AssetSpec(
            RAW_RECORDINGS,
            group_name=GROUP,
            description="The `recordings` table: one row per recording of the source read into "
            "canonical form.",
        ),
        AssetSpec(
            HAND_FRAMES,
            group_name=GROUP,
            description="Both hands as MANO-21 joints in the camera frame (m) with visibility, one row "
            "per frame, sorted by recording and frame.",
        ),
        AssetSpec(
            PRIMITIVES,
            group_name=GROUP,
            description="Timestamped language primitives (actor, objects, label) from the release, the "
            "source's own annotations, or derived from the task.",
        ),
        AssetSpec(
            QUARANTINE,
            group_name=GROUP,
            description="Recordings whose files are bad: which file, and why.",
        ),
        AssetSpec(
            PRIMITIVE_SCORES,
            group_name=GROUP,
            description="Every primitive checked against the hands: actor agreement, onset/end drift, "
            "coverage, and the refined span and actor (docs/primitives.md).",
        ),
    ],
    check_specs=INGESTION_CHECK_SPECS,
    can_subset=False,
    description="One read pass over a source's roots; its recordings, hand frames, primitives and "
    "quarantine (with its splits and license row) are published together or not at all.",
)
def ingest_source(context: AssetExecutionContext, openego: OpenEgoResource):
    openego.settings().bind_warehouse()  # warehouse_uri set: this data dir's Parquet lives on S3
    cfg = openego.platform_config()
    run = _ingest_shards(context, openego)
    recs = _read_shards(cfg.data_dir, "recordings", run.read)
    frames_meta, frame_checks, frame_stats = _frames_checks(cfg.data_dir, run.read)
    prims = _read_shards(cfg.data_dir, "primitives", run.read)
    res = ingest.StageResult(",".join(r.source for r in run.results))
    for r in run.results:
        res.recordings += r.recordings
        res.reused += r.reused
        res.parts_linked += r.parts_linked
        res.parts_written += r.parts_written
        res.quarantined += r.quarantined
        for name, n in r.readers.items():
            res.readers[name] = res.readers.get(name, 0) + n
    roots = run.roots
    shard_meta: dict[str, Any] = {
        "shards_read": MetadataValue.json(run.read),
        "skipped": MetadataValue.json(run.skipped),
        "all_skipped": bool(run.skipped) and not run.read,
        # Found unchanged by `openego ingest` before any run, and run nowhere (runner.plan_shards).
        "unchanged_not_run": MetadataValue.json(list(openego.unchanged_shards)),
    }
    total = res.recordings + len(res.quarantined)
    limit = openego.quarantine_limit()
    # Previews of what this run published; a run that read nothing draws none (charts cost ~1 s).
    previews = (
        _previews(cfg.data_dir, run.results, recs, frame_stats, context.log)
        if run.read
        else {"hand_frames": {}, "quarantine": {}}
    )
    yield MaterializeResult(
        asset_key=RAW_RECORDINGS,
        data_version=run.data_version,
        metadata={
            **shard_meta,
            "recordings": res.recordings,
            # Of `recordings`: copied from the shard's published rows (files unchanged), and read.
            "recordings_reused": res.reused,
            "recordings_read": res.recordings - res.reused,
            "roots": MetadataValue.json([r.model_dump() for r in roots]),
            "readers": MetadataValue.json(res.readers),
            "preview": _md_table(
                recs.select(["recording_id", "task", "num_frames", "fps", "video_uri"]).to_pylist()
            ),
        },
        check_results=[
            _check("recording_ids_well_formed", quality.check_recording_ids(recs), asset_key=RAW_RECORDINGS)
        ],
    )
    yield MaterializeResult(
        asset_key=HAND_FRAMES,
        data_version=run.data_version,
        metadata={
            **shard_meta,
            **frames_meta,
            # Parts of the shards read: unchanged ones hard-linked whole, the others written anew.
            "parts_linked": res.parts_linked,
            "parts_written": res.parts_written,
            **previews["hand_frames"],
        },
        check_results=[
            _check("visible_joints_finite", frame_checks["finite"], asset_key=HAND_FRAMES),
            _check("visible_joints_in_front_of_camera", frame_checks["in_front"], asset_key=HAND_FRAMES),
            _check(
                "bone_lengths_stable",
                frame_checks["bones"],
                AssetCheckSeverity.ERROR
                if any(quality.bone_check_is_error(r.source) for r in run.results)
                else AssetCheckSeverity.WARN,
                asset_key=HAND_FRAMES,
            ),
        ],
    )
    yield MaterializeResult(
        asset_key=PRIMITIVES,
        data_version=run.data_version,
        metadata={**shard_meta, **_primitives_metadata(prims)},
        check_results=[
            _check(
                "primitives_inside_recording",
                quality.check_primitives_inside(prims, recs),
                asset_key=PRIMITIVES,
            )
        ],
    )
    yield _primitive_scores_result(cfg.data_dir, run.read, run.data_version)
    yield MaterializeResult(
        asset_key=QUARANTINE,
        data_version=run.data_version,
        metadata={
            **shard_meta,
            "quarantined": len(res.quarantined),
            "of_recordings": total,
            "quarantine_reasons": _md_table([{"file": q.file, "reason": q.reason} for q in res.quarantined]),
            **previews["quarantine"],
        },
        check_results=[
            _check(
                "quarantine_rate_below_limit",
                quality.CheckOutcome(
                    limit is None or len(res.quarantined) <= limit * total,
                    f"{len(res.quarantined)} of {total} quarantined (limit {limit})",
                    {"quarantined": len(res.quarantined), "recordings": total, "limit": limit},
                ),
                asset_key=QUARANTINE,
            )
        ],
    )


def _primitive_scores_result(data_dir, keys: list[str], version: DataVersion) -> MaterializeResult:
    """Distributions and worst examples as metadata; the per-source thresholds as a WARN check,
    over the shards `keys` the run read (like the other checks: a skipped shard's rows did not
    change since their last check; a failing source fails the check and is named)."""
    sources = sorted({parse_partition_key(k)[0] for k in keys})
    con = duckdb.connect()  # the summary's SQL over these shards' rows, not the whole catalog
    try:
        for table in ("primitive_scores", "primitives"):
            t = _read_shards(data_dir, table, keys)
            if "source" not in t.column_names:
                src = [rid.split("/", 1)[0] for rid in t.column("recording_id").to_pylist()]
                t = t.append_column("source", pa.array(src, pa.string()))
            con.register(table, t)
        summaries = {s: primitive_report.summarize(con, s).get(s) for s in sources}
    finally:
        con.close()
    bad: list[str] = []
    facts: dict = {}
    meta: dict = {"primitives": sum(x["primitives"] for x in summaries.values() if x)}
    for source, summary in summaries.items():
        if summary is None:
            continue
        bad += [f"{source}: {b}" for b in primitive_report.failures(summary)]
        facts[source] = {
            k: summary[k] for k in ("actor_ok_share", "boundaries_ok_share", "mean_coverage", "refined")
        }
        meta[f"{source}_by_origin"] = MetadataValue.json(summary["by_origin"])
        meta[f"{source}_summary"] = MetadataValue.md(primitive_report.markdown(source, summary))
    outcome = quality.CheckOutcome(
        not bad, "; ".join(bad) or ("within thresholds" if facts else "no primitives to score"), facts
    )
    return MaterializeResult(
        asset_key=PRIMITIVE_SCORES,
        data_version=version,
        metadata=meta,
        check_results=[
            _check(
                "primitive_scores_within_thresholds",
                outcome,
                AssetCheckSeverity.WARN,
                asset_key=PRIMITIVE_SCORES,
            )
        ],
    )


def _primitives_metadata(t) -> dict:
    n = t.num_rows
    by_actor = {d["values"]: d["counts"] for d in pc.value_counts(t.column("actor")).to_pylist()} if n else {}
    by_origin = (
        {d["values"]: d["counts"] for d in pc.value_counts(t.column("origin")).to_pylist()} if n else {}
    )
    return {
        "primitives": n,
        "by_actor": MetadataValue.json(by_actor),
        "by_origin": MetadataValue.json(by_origin),
        "preview": _md_table(t.select(["recording_id", "t_start", "t_end", "actor", "label"]).to_pylist()),
    }


@asset(
    group_name=GROUP,
    partitions_def=shard_partitions,
    backfill_policy=shard_backfill,
    deps=[RAW_RECORDINGS],
    check_specs=[AssetCheckSpec("every_source_licensed", asset="license_manifest")],
    description="The source's license: id, URL, attribution, commercial use, derivatives, redistribution.",
)
def license_manifest(context: AssetExecutionContext, openego: OpenEgoResource) -> MaterializeResult:
    cfg = openego.platform_config()
    sources = sorted(_shards_by_source(context))
    written = [ingest.write_license_manifest(cfg.data_dir, s, only_changed=True) for s in sources]
    _refresh_catalog(cfg.data_dir, changed=any(written))
    manifest = warehouse.read_table(cfg.data_dir, "license_manifest")
    # The check over the run's shards (a whole source's recordings is 128 files per run).
    recs = _read_shards(cfg.data_dir, "recordings", list(context.partition_keys), columns=["source"])
    rows = manifest.filter(pc.is_in(manifest.column("source"), pa.array(sources))).to_pylist()
    meta = {k: (v if not isinstance(v, bool) else bool(v)) for k, v in rows[0].items() if k != "source"}
    return MaterializeResult(
        metadata={**meta, "sources": MetadataValue.json(sources)},
        check_results=[_check("every_source_licensed", quality.check_sources_licensed(recs, manifest))],
    )


@asset(
    group_name=GROUP,
    partitions_def=shard_partitions,
    backfill_policy=shard_backfill,
    deps=[RAW_RECORDINGS],
    check_specs=[AssetCheckSpec("splits_disjoint", asset="splits")],
    description="Deterministic train/held-out split (10% held out by hash of recording id and seed), per "
    "shard; a shard whose rows and split settings did not change is not read again.",
)
def splits(context: AssetExecutionContext, openego: OpenEgoResource) -> MaterializeResult:
    cfg = openego.platform_config()
    recomputed: list[str] = []
    skipped: list[str] = []
    for source, shard_list in _shards_by_source(context).items():
        for shard in shard_list:
            t = ingest.write_splits(cfg.data_dir, source, cfg, shard)
            (skipped if t is None else recomputed).append(partition_key(source, shard))
    _refresh_catalog(cfg.data_dir, changed=bool(recomputed))
    keys = list(context.partition_keys)
    t = _read_shards(cfg.data_dir, "splits", keys)
    recs = _read_shards(cfg.data_dir, "recordings", keys)
    counts = ingest.split_counts(t)
    return MaterializeResult(
        metadata={
            "train": counts.get("train", 0),
            "heldout": counts.get("heldout", 0),
            "seed": cfg.split_seed,
            "split_by": cfg.split_by,
            "recomputed": MetadataValue.json(recomputed),
            "skipped": MetadataValue.json(skipped),
            "config": MetadataValue.json(
                json.loads(cfg.model_dump_json(include={"heldout_fraction", "split_seed", "split_by"}))
            ),
        },
        check_results=[_check("splits_disjoint", quality.check_splits_disjoint(t, recs))],
    )


INGESTION_ASSETS = [ingest_source, license_manifest, splits]
