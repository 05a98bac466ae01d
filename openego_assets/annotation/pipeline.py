"""The ingest's one call per recording: derived fine-grained primitives, and every primitive scored.

`annotate_and_score(data, existing)` returns the derived primitives (for sources with no
segment-level language) and one `PrimitiveScore` per primitive, existing and derived alike.
"""

from __future__ import annotations

import numpy as np

from openego_assets.annotation.base import Annotator, ClipInput
from openego_assets.annotation.derived import DerivedAnnotator
from openego_assets.annotation.kinematics import hand_kinematics
from openego_assets.annotation.scoring import score_primitives
from openego_assets.recording import RecordingData
from schemas.records import Primitive, PrimitiveScore

# Sources whose readers give no segment-level language (one task or sentence per recording).
DERIVE_SOURCES = frozenset({"hot3d", "hocap", "egodex"})
WHOLE_SPAN = 0.9  # a primitive covering this share of the recording is not segment-level


def _camera_to_world(data: RecordingData) -> np.ndarray | None:
    c2w = data.extras.get("camera_to_world")
    if c2w is None:
        return None
    c2w = np.asarray(c2w, np.float64)
    return c2w if c2w.shape == (len(data.frames), 4, 4) and np.isfinite(c2w).all() else None


def has_segment_language(primitives: list[Primitive], duration_s: float) -> bool:
    return any((p.t_end - p.t_start) < WHOLE_SPAN * duration_s for p in primitives)


def annotate_and_score(
    data: RecordingData, existing: list[Primitive], annotator: Annotator | None = None
) -> tuple[list[Primitive], list[PrimitiveScore]]:
    """(derived primitives, scores of `existing` + derived) for one read recording."""
    f = data.frames
    if len(f) == 0:
        return [], []
    c2w = _camera_to_world(data)
    derived: list[Primitive] = []
    duration = float(f.t_s[-1] - f.t_s[0])
    if data.recording.source in DERIVE_SOURCES and not has_segment_language(existing, duration):
        annotator = annotator or DerivedAnnotator(c2w)
        clip = ClipInput(
            recording=data.recording,
            frames=f,
            t_start=float(f.t_s[0]),
            t_end=float(f.t_s[-1]),
            existing=list(existing),
            objects=list(data.objects),
        )
        derived = annotator.annotate(clip)
    kin = hand_kinematics(f, data.objects, c2w)
    return derived, score_primitives(existing + derived, f, kin=kin)
