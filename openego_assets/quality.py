"""Data-quality checks over warehouse tables (plain Python; the Dagster asset checks call these)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from openego_assets import warehouse
from openego_assets.recording import HandFrames
from openego_assets.transforms.geometry import finite_xyz
from openego_assets.transforms.skeleton import bone_length_cv
from schemas.joints import NUM_JOINTS

# Hands detected per frame and back-projected with depth are not rigid skeletons: their bone
# lengths jitter with the landmarks and the depth. Model-based sources must be near-rigid.
BONE_CV_LIMIT = {"captaincook4d": 0.6, "hoi4d": 0.6}
DEFAULT_BONE_CV_LIMIT = 0.05


def bone_check_is_error(source: str) -> bool:
    """Whether a failed bone-length check means bad data (and blocks training).

    Only for model-based sources: detected hands exceed even their loose limit on clean data (the
    samples' CaptainCook4D reaches a CV of 2.1, HOI4D 0.64), so for them the check is a warning."""
    return source not in BONE_CV_LIMIT


@dataclass
class CheckOutcome:
    passed: bool
    description: str
    metadata: dict = field(default_factory=dict)


def check_visible_joints_finite(frames: pa.Table) -> CheckOutcome:
    return finite_outcome(_bad_joints(warehouse.hand_frames_from_arrow(frames)))


def check_visible_in_front(frames: pa.Table) -> CheckOutcome:
    return in_front_outcome(_depth_range(warehouse.hand_frames_from_arrow(frames)))


def _bad_joints(f: HandFrames) -> int:
    return sum(int((f.visible(h) & ~finite_xyz(f.joints(h))).sum()) for h in ("left", "right"))


def _depth_range(f: HandFrames) -> dict:
    zs = [f.joints(h)[..., 2][f.visible(h)] for h in ("left", "right")]
    z = np.concatenate(zs) if zs else np.zeros(0)
    return {
        "behind_camera": int((z <= 0).sum()),
        "min_z_m": float(z.min()) if z.size else None,
        "max_z_m": float(z.max()) if z.size else None,
    }


def finite_outcome(bad_joints: int) -> CheckOutcome:
    """`check_visible_joints_finite`'s outcome from its count (of rows, or their statistics)."""
    return CheckOutcome(
        bad_joints == 0, f"{bad_joints} visible joints are not finite", {"bad_joints": bad_joints}
    )


def in_front_outcome(depth: dict) -> CheckOutcome:
    """`check_visible_in_front`'s outcome from `behind_camera`, `min_z_m` and `max_z_m`."""
    meta = {k: depth[k] for k in ("behind_camera", "min_z_m", "max_z_m")}
    behind = meta["behind_camera"]
    return CheckOutcome(behind == 0, f"{behind} visible joints have z <= 0", meta)


def _rows_by_recording(ids: pa.ChunkedArray) -> list[tuple[str | None, np.ndarray]]:
    """(recording id, its row numbers) in the order the ids first appear; one pass (a comparison
    of every row per recording was quadratic in a shard's recordings)."""
    if len(ids) == 0:
        return []
    enc = pc.dictionary_encode(ids.combine_chunks())
    codes = enc.indices.fill_null(-1).to_numpy(zero_copy_only=False).astype(np.int64)
    names = enc.dictionary.to_pylist()
    order = np.argsort(codes, kind="stable")
    values, first, counts = np.unique(codes, return_index=True, return_counts=True)
    stops = np.cumsum(counts)
    groups = [
        (None if c < 0 else names[c], order[stop - n : stop])
        for c, n, stop in zip(values.tolist(), counts.tolist(), stops.tolist(), strict=True)
    ]
    return [groups[i] for i in np.argsort(first, kind="stable").tolist()]


def check_bone_lengths_stable(frames: pa.Table, source: str) -> CheckOutcome:
    """Per recording and hand, the largest coefficient of variation of a bone length."""
    return bone_outcome(
        {
            "bones": _worst_bone(
                warehouse.hand_frames_from_arrow(frames), frames.column("recording_id"), source
            )
        }
    )


def _worst_bone(f: HandFrames, ids: pa.ChunkedArray, source: str) -> dict:
    # Decoded once and grouped in numpy: Arrow's filter/take on nested fixed-size lists is not
    # trusted (pyarrow 26 returns garbage for sliced inputs).
    limit = BONE_CV_LIMIT.get(source, DEFAULT_BONE_CV_LIMIT)
    worst, worst_id = 0.0, None
    for rid, sel in _rows_by_recording(ids):
        for hand in ("left", "right"):
            cv = bone_length_cv(f.joints(hand)[sel], f.visible(hand)[sel])
            if cv > worst:
                worst, worst_id = cv, f"{rid} ({hand})"
    return {"worst_cv": worst, "limit": limit, "worst_recording": worst_id}


def check_primitives_inside(primitives: pa.Table, recordings: pa.Table) -> CheckOutcome:
    dur = dict(
        zip(
            recordings.column("recording_id").to_pylist(),
            recordings.column("duration_s").to_pylist(),
            strict=True,
        )
    )
    fps = dict(
        zip(recordings.column("recording_id").to_pylist(), recordings.column("fps").to_pylist(), strict=True)
    )
    outside = []
    for rid, t0, t1, pid in zip(
        primitives.column("recording_id").to_pylist(),
        primitives.column("t_start").to_pylist(),
        primitives.column("t_end").to_pylist(),
        primitives.column("primitive_id").to_pylist(),
        strict=True,
    ):
        if rid not in dur:
            outside.append(f"{pid}: unknown recording")
            continue
        eps = 1.0 / fps[rid]
        if t0 < -eps or t1 > dur[rid] + eps or t1 < t0:
            outside.append(f"{pid}: [{t0}, {t1}] outside [0, {dur[rid]:.3f}]")
    return CheckOutcome(
        not outside, f"{len(outside)} primitives outside their recording", {"examples": outside[:5]}
    )


def check_sources_licensed(recordings: pa.Table, manifest: pa.Table) -> CheckOutcome:
    have = set(manifest.column("source").to_pylist())
    used = set(recordings.column("source").to_pylist())
    missing = sorted(used - have)
    return CheckOutcome(not missing, f"sources without a license row: {missing}", {"missing": missing})


def check_splits_disjoint(splits: pa.Table, recordings: pa.Table) -> CheckOutcome:
    ids = splits.column("recording_id").to_pylist()
    dup = len(ids) - len(set(ids))
    missing = sorted(set(recordings.column("recording_id").to_pylist()) - set(ids))
    ok = dup == 0 and not missing
    return CheckOutcome(
        ok,
        f"{dup} recordings in two splits, {len(missing)} without a split",
        {"duplicates": dup, "missing": missing[:5]},
    )


def check_recording_ids(recordings: pa.Table) -> CheckOutcome:
    rows = recordings.select(["recording_id", "source", "native_id"]).to_pylist()
    bad = [r["recording_id"] for r in rows if r["recording_id"] != f"{r['source']}/{r['native_id']}"]
    dup = len(rows) - len({r["recording_id"] for r in rows})
    return CheckOutcome(
        not bad and dup == 0, f"{len(bad)} malformed ids, {dup} duplicates", {"malformed": bad[:5]}
    )


# --- hand-frame checks from statistics kept per part file -----------------------------------
# The ingest computes these when it writes a part of hand_frames and keeps them in the shard's
# manifest, so the checks of a shard whose parts did not change read no frames back. Every field
# combines exactly over parts (sums, min/max, the first worst bone).


FRAME_STATS_FORMAT = 1  # statistics of another format are computed again from the rows


def frame_stats(frames: pa.Table, source: str) -> dict:
    """The hand-frame checks' statistics of some rows (whole recordings) of one source, as JSON."""
    if not frames.num_rows:
        return combine_frame_stats([], source)
    f = warehouse.hand_frames_from_arrow(frames)  # once, for every statistic
    wrist = f.right_joints[:, 0][f.right_visible[:, 0]]
    return {
        "format": FRAME_STATS_FORMAT,
        "rows": frames.num_rows,
        "recordings": len(pc.unique(frames.column("recording_id"))),
        "bad_joints": _bad_joints(f),
        **_depth_range(f),
        "left_visible": int(f.left_visible.sum()),
        "right_visible": int(f.right_visible.sum()),
        "left_visible_per_joint": f.left_visible.sum(0).astype(int).tolist(),
        "right_visible_per_joint": f.right_visible.sum(0).astype(int).tolist(),
        "frames_with_a_hand": int((f.left_visible.any(1) | f.right_visible.any(1)).sum()),
        "right_wrist_sum": [float(x) for x in wrist.astype(np.float64).sum(0)],
        "right_wrist_n": len(wrist),
        "bones": _worst_bone(f, frames.column("recording_id"), source),
    }


def combine_frame_stats(parts: list[dict], source: str | None = None) -> dict:
    """The statistics of several parts' rows together (of one source: one bone limit; `source`
    gives the limit where there are no parts)."""
    zmins = [p["min_z_m"] for p in parts if p["min_z_m"] is not None]
    zmaxs = [p["max_z_m"] for p in parts if p["max_z_m"] is not None]
    worst = None
    for p in parts:  # the first of the largest, as one pass over all the rows finds it
        if p["bones"]["worst_recording"] is not None and (
            worst is None or p["bones"]["worst_cv"] > worst["worst_cv"]
        ):
            worst = p["bones"]
    limits = [p["bones"]["limit"] for p in parts]
    limit = limits[0] if limits else BONE_CV_LIMIT.get(source or "", DEFAULT_BONE_CV_LIMIT)
    return {
        "format": FRAME_STATS_FORMAT,
        "rows": sum(p["rows"] for p in parts),
        "recordings": sum(p["recordings"] for p in parts),
        "bad_joints": sum(p["bad_joints"] for p in parts),
        "behind_camera": sum(p["behind_camera"] for p in parts),
        "min_z_m": min(zmins) if zmins else None,
        "max_z_m": max(zmaxs) if zmaxs else None,
        "left_visible": sum(p["left_visible"] for p in parts),
        "right_visible": sum(p["right_visible"] for p in parts),
        "left_visible_per_joint": [
            sum(p["left_visible_per_joint"][j] for p in parts) for j in range(NUM_JOINTS)
        ],
        "right_visible_per_joint": [
            sum(p["right_visible_per_joint"][j] for p in parts) for j in range(NUM_JOINTS)
        ],
        "frames_with_a_hand": sum(p["frames_with_a_hand"] for p in parts),
        "right_wrist_sum": [float(sum(p["right_wrist_sum"][i] for p in parts)) for i in range(3)],
        "right_wrist_n": sum(p["right_wrist_n"] for p in parts),
        "bones": worst or {"worst_cv": 0.0, "limit": limit, "worst_recording": None},
    }


def bone_outcome(stats: dict) -> CheckOutcome:
    """`check_bone_lengths_stable`'s outcome from the statistics of the rows it would look at."""
    b = stats["bones"]
    return CheckOutcome(
        b["worst_cv"] <= b["limit"],
        f"worst bone-length variation {b['worst_cv']:.4f} (limit {b['limit']}) in {b['worst_recording']}",
        dict(b),
    )
