"""One read pass per source partition (`ingest_source`: recordings, hand frames, primitives,
quarantine as one multi-asset), then the license manifest and splits assets."""

import json

import numpy as np
import pyarrow.compute as pc
from dagster import (
    AssetCheckResult,
    AssetCheckSeverity,
    AssetCheckSpec,
    AssetExecutionContext,
    AssetKey,
    AssetSpec,
    MaterializeResult,
    MetadataValue,
    asset,
    multi_asset,
)

from openego_assets import ingest, quality, warehouse
from openego_assets.annotation import report as primitive_report
from orchestration.assets.previews import preview_metadata
from orchestration.partitions import source_partitions
from orchestration.resources import OpenEgoResource

GROUP = "ingestion"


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


@multi_asset(
    name="ingest_source",
    partitions_def=source_partitions,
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
    cfg = openego.platform_config()
    source = context.partition_key
    roots = openego.reader_roots(source)
    if not roots:
        context.log.warning(f"no roots configured for {source}: its partitions will be empty")
    count = 0

    def progress(rid: str) -> None:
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
    )
    warehouse.refresh_catalog(cfg.data_dir)
    recs = warehouse.read_table(cfg.data_dir, "recordings", [source])
    frames = warehouse.read_table(cfg.data_dir, "hand_frames", [source])
    prims = warehouse.read_table(cfg.data_dir, "primitives", [source])
    total = res.recordings + len(res.quarantined)
    limit = openego.quarantine_limit()
    previews = preview_metadata(
        cfg.data_dir, source, recs, frames, [q.reason for q in res.quarantined], context.log
    )
    yield MaterializeResult(
        asset_key=RAW_RECORDINGS,
        metadata={
            "recordings": res.recordings,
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
        metadata={**_frames_metadata(cfg.data_dir, source, frames), **previews["hand_frames"]},
        check_results=[
            _check(
                "visible_joints_finite", quality.check_visible_joints_finite(frames), asset_key=HAND_FRAMES
            ),
            _check(
                "visible_joints_in_front_of_camera",
                quality.check_visible_in_front(frames),
                asset_key=HAND_FRAMES,
            ),
            _check(
                "bone_lengths_stable",
                quality.check_bone_lengths_stable(frames, source),
                AssetCheckSeverity.ERROR if quality.bone_check_is_error(source) else AssetCheckSeverity.WARN,
                asset_key=HAND_FRAMES,
            ),
        ],
    )
    yield MaterializeResult(
        asset_key=PRIMITIVES,
        metadata=_primitives_metadata(prims),
        check_results=[
            _check(
                "primitives_inside_recording",
                quality.check_primitives_inside(prims, recs),
                asset_key=PRIMITIVES,
            )
        ],
    )
    yield _primitive_scores_result(cfg.data_dir, source)
    yield MaterializeResult(
        asset_key=QUARANTINE,
        metadata={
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


def _primitive_scores_result(data_dir, source: str) -> MaterializeResult:
    """Distributions and worst examples as metadata; the per-source thresholds as a WARN check."""
    con = warehouse.connect(data_dir)
    try:
        summary = primitive_report.summarize(con, source).get(source)
    finally:
        con.close()
    if summary is None:
        outcome = quality.CheckOutcome(True, "no primitives to score", {})
        meta: dict = {"primitives": 0}
    else:
        bad = primitive_report.failures(summary)
        outcome = quality.CheckOutcome(
            not bad,
            "; ".join(bad) or "within thresholds",
            {k: summary[k] for k in ("actor_ok_share", "boundaries_ok_share", "mean_coverage", "refined")},
        )
        meta = {
            "primitives": summary["primitives"],
            "by_origin": MetadataValue.json(summary["by_origin"]),
            "summary": MetadataValue.md(primitive_report.markdown(source, summary)),
        }
    return MaterializeResult(
        asset_key=PRIMITIVE_SCORES,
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


def _frames_metadata(data_dir, source: str, t) -> dict:
    rows = t.num_rows
    f = warehouse.hand_frames_from_arrow(t)
    coverage = {
        "left_visible_fraction": float(f.left_visible.mean()) if rows else 0.0,
        "right_visible_fraction": float(f.right_visible.mean()) if rows else 0.0,
        "frames_with_a_hand": float((f.left_visible.any(1) | f.right_visible.any(1)).mean()) if rows else 0.0,
    }
    wrist = f.right_joints[:, 0][f.right_visible[:, 0]] if rows else np.zeros((0, 3))
    return {
        "frames": rows,
        "recordings": len(pc.unique(t.column("recording_id"))) if rows else 0,
        **coverage,
        "right_wrist_mean_m": MetadataValue.json(
            [round(float(x), 4) for x in wrist.mean(0)] if len(wrist) else []
        ),
        "path": MetadataValue.path(str(warehouse.partition_dir(data_dir, "hand_frames", source))),
    }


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
    partitions_def=source_partitions,
    deps=[RAW_RECORDINGS],
    check_specs=[AssetCheckSpec("every_source_licensed", asset="license_manifest")],
    description="The source's license: id, URL, attribution, commercial use, derivatives, redistribution.",
)
def license_manifest(context: AssetExecutionContext, openego: OpenEgoResource) -> MaterializeResult:
    cfg = openego.platform_config()
    source = context.partition_key
    ingest.write_license_manifest(cfg.data_dir, source)
    warehouse.refresh_catalog(cfg.data_dir)
    manifest = warehouse.read_table(cfg.data_dir, "license_manifest")
    recs = warehouse.read_table(cfg.data_dir, "recordings")
    row = manifest.filter(pc.equal(manifest.column("source"), source)).to_pylist()[0]
    return MaterializeResult(
        metadata={k: (v if not isinstance(v, bool) else bool(v)) for k, v in row.items() if k != "source"},
        check_results=[_check("every_source_licensed", quality.check_sources_licensed(recs, manifest))],
    )


@asset(
    group_name=GROUP,
    partitions_def=source_partitions,
    deps=[RAW_RECORDINGS],
    check_specs=[AssetCheckSpec("splits_disjoint", asset="splits")],
    description="Deterministic train/held-out split (10% held out by hash of recording id and seed).",
)
def splits(context: AssetExecutionContext, openego: OpenEgoResource) -> MaterializeResult:
    cfg = openego.platform_config()
    source = context.partition_key
    t = ingest.write_splits(cfg.data_dir, source, cfg)
    warehouse.refresh_catalog(cfg.data_dir)
    recs = warehouse.read_table(cfg.data_dir, "recordings", [source])
    counts = ingest.split_counts(t)
    return MaterializeResult(
        metadata={
            "train": counts.get("train", 0),
            "heldout": counts.get("heldout", 0),
            "seed": cfg.split_seed,
            "split_by": cfg.split_by,
            "config": MetadataValue.json(
                json.loads(cfg.model_dump_json(include={"heldout_fraction", "split_seed", "split_by"}))
            ),
        },
        check_results=[_check("splits_disjoint", quality.check_splits_disjoint(t, recs))],
    )


INGESTION_ASSETS = [ingest_source, license_manifest, splits]
