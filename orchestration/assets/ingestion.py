"""raw sources -> unified joints -> primitives -> license manifest -> splits, one partition per source."""

import json

import numpy as np
import pyarrow.compute as pc
from dagster import (
    AssetCheckResult,
    AssetCheckSeverity,
    AssetCheckSpec,
    AssetExecutionContext,
    MaterializeResult,
    MetadataValue,
    asset,
)

from openego_assets import ingest, quality, warehouse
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


def _check(name: str, outcome: quality.CheckOutcome, severity=AssetCheckSeverity.ERROR) -> AssetCheckResult:
    meta = {
        k: MetadataValue.json(v) if isinstance(v, (list, dict)) else v
        for k, v in outcome.metadata.items()
        if v is not None
    }
    return AssetCheckResult(
        check_name=name,
        passed=outcome.passed,
        severity=severity,
        description=outcome.description,
        metadata=meta,
    )


@asset(
    group_name=GROUP,
    partitions_def=source_partitions,
    check_specs=[
        AssetCheckSpec(
            "recording_ids_well_formed",
            asset="raw_recordings",
            description="recording_id = <source>/<native id>, unique",
        ),
        AssetCheckSpec(
            "quarantine_below_half",
            asset="raw_recordings",
            description="fewer than half of the recordings quarantined",
        ),
    ],
    description="Every recording of a source read by its readers into canonical form: the `recordings` "
    "and `quarantine` tables; frames and primitives staged for the next assets.",
)
def raw_recordings(context: AssetExecutionContext, openego: OpenEgoResource) -> MaterializeResult:
    cfg = openego.platform_config()
    source = context.partition_key
    roots = cfg.sources.get(source, [])
    if not roots:
        context.log.warning(f"no roots configured for {source}: its partitions will be empty")
    count = 0

    def progress(rid: str) -> None:
        nonlocal count
        count += 1
        if count % 50 == 0:
            context.log.info(f"{source}: {count} recordings read (last {rid})")

    res = ingest.stage_source(cfg.data_dir, source, roots, progress)
    warehouse.refresh_catalog(cfg.data_dir)
    recs = warehouse.read_table(cfg.data_dir, "recordings", [source])
    total = res.recordings + len(res.quarantined)
    checks = [
        _check("recording_ids_well_formed", quality.check_recording_ids(recs)),
        _check(
            "quarantine_below_half",
            quality.CheckOutcome(
                len(res.quarantined) * 2 < max(total, 1), f"{len(res.quarantined)} of {total} quarantined"
            ),
            AssetCheckSeverity.WARN,
        ),
    ]
    return MaterializeResult(
        metadata={
            "recordings": res.recordings,
            "frames": res.frames,
            "quarantined": len(res.quarantined),
            "roots": MetadataValue.json([r.model_dump() for r in roots]),
            "readers": MetadataValue.json(res.readers),
            "quarantine_reasons": _md_table([{"file": q.file, "reason": q.reason} for q in res.quarantined]),
            "preview": _md_table(
                recs.select(["recording_id", "task", "num_frames", "fps", "video_uri"]).to_pylist()
            ),
        },
        check_results=checks,
    )


@asset(
    group_name=GROUP,
    partitions_def=source_partitions,
    deps=[raw_recordings],
    check_specs=[
        AssetCheckSpec("visible_joints_finite", asset="hand_frames"),
        AssetCheckSpec("visible_joints_in_front_of_camera", asset="hand_frames", description="z > 0"),
        AssetCheckSpec(
            "bone_lengths_stable", asset="hand_frames", description="bone lengths constant over a recording"
        ),
    ],
    description="Both hands as MANO-21 joints in the camera frame (m) with visibility, one row per frame, "
    "sorted by recording and frame.",
)
def hand_frames(context: AssetExecutionContext, openego: OpenEgoResource) -> MaterializeResult:
    cfg = openego.platform_config()
    source = context.partition_key
    rows = ingest.publish_hand_frames(cfg.data_dir, source)
    warehouse.refresh_catalog(cfg.data_dir)
    t = warehouse.read_table(cfg.data_dir, "hand_frames", [source])
    f = warehouse.hand_frames_from_arrow(t)
    coverage = {
        "left_visible_fraction": float(f.left_visible.mean()) if rows else 0.0,
        "right_visible_fraction": float(f.right_visible.mean()) if rows else 0.0,
        "frames_with_a_hand": float((f.left_visible.any(1) | f.right_visible.any(1)).mean()) if rows else 0.0,
    }
    wrist = f.right_joints[:, 0][f.right_visible[:, 0]] if rows else np.zeros((0, 3))
    return MaterializeResult(
        metadata={
            "frames": rows,
            "recordings": len(pc.unique(t.column("recording_id"))) if rows else 0,
            **coverage,
            "right_wrist_mean_m": MetadataValue.json(
                [round(float(x), 4) for x in wrist.mean(0)] if len(wrist) else []
            ),
            "path": MetadataValue.path(str(warehouse.partition_dir(cfg.data_dir, "hand_frames", source))),
        },
        check_results=[
            _check("visible_joints_finite", quality.check_visible_joints_finite(t)),
            _check("visible_joints_in_front_of_camera", quality.check_visible_in_front(t)),
            _check("bone_lengths_stable", quality.check_bone_lengths_stable(t, source)),
        ],
    )


@asset(
    group_name=GROUP,
    partitions_def=source_partitions,
    deps=[raw_recordings],
    check_specs=[AssetCheckSpec("primitives_inside_recording", asset="primitives")],
    description="Timestamped language primitives (actor, objects, label) from the release, the source's own "
    "annotations, or derived from the task.",
)
def primitives(context: AssetExecutionContext, openego: OpenEgoResource) -> MaterializeResult:
    cfg = openego.platform_config()
    source = context.partition_key
    n = ingest.publish_primitives(cfg.data_dir, source)
    warehouse.refresh_catalog(cfg.data_dir)
    t = warehouse.read_table(cfg.data_dir, "primitives", [source])
    recs = warehouse.read_table(cfg.data_dir, "recordings", [source])
    by_actor = {d["values"]: d["counts"] for d in pc.value_counts(t.column("actor")).to_pylist()} if n else {}
    by_origin = (
        {d["values"]: d["counts"] for d in pc.value_counts(t.column("origin")).to_pylist()} if n else {}
    )
    return MaterializeResult(
        metadata={
            "primitives": n,
            "by_actor": MetadataValue.json(by_actor),
            "by_origin": MetadataValue.json(by_origin),
            "preview": _md_table(
                t.select(["recording_id", "t_start", "t_end", "actor", "label"]).to_pylist()
            ),
        },
        check_results=[_check("primitives_inside_recording", quality.check_primitives_inside(t, recs))],
    )


@asset(
    group_name=GROUP,
    partitions_def=source_partitions,
    deps=[raw_recordings],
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
    deps=[raw_recordings],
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


INGESTION_ASSETS = [raw_recordings, hand_frames, primitives, license_manifest, splits]
