"""Every primitive, whatever its origin, checked against what the hands do; and refined.

Scores (one `PrimitiveScore` row per primitive):
- `actor_agreement`: a single hand's share of the two hands' motion in the span (wrist travel
  plus the travel of an object it holds); for `both_hands`, the quieter hand's motion over the
  mean of the two (1 = equal). Null for `person`, or when neither hand moves at all.
- `onset_drift_s` / `end_drift_s`: from t_start (t_end) to the nearest motion onset (offset) of
  the named hand(s), signed (positive: the motion starts after the span does). Null when the
  actor never moves in the recording.
- `coverage`: share of the span's frames in which the actor's wrist is tracked.

Refinement (`refine=True`, the default): the actor becomes the one the kinematics say when
`actor_ok` is false; when `boundaries_ok` is false or the actor changed, each boundary snaps to
the nearest onset/offset of the (refined) actor's merged segments within `SNAP_WINDOW_S`.
The primitive's own row is never changed: the refined values sit beside the scores.
"""

from __future__ import annotations

import numpy as np

from openego_assets.annotation.base import ObjectTrack
from openego_assets.annotation.kinematics import Kinematics, hand_kinematics
from openego_assets.recording import HandFrames
from schemas.records import Primitive, PrimitiveScore
from schemas.sources import Actor

SCORER = "scoring:v1"
SINGLE_SHARE_MIN = 0.6  # a named single hand must do at least this share of the motion
BOTH_BALANCE_MIN = 0.3  # both_hands: the quieter hand does at least 15% of the motion (bimanual actions are often asymmetric)
MIN_MOTION_M = 0.02  # less total travel than this in the span: nothing to judge the actor by
ONSET_DRIFT_MAX_S = 0.4  # |onset_drift_s| above this flags the span's boundaries
# The hands keep moving after an action (returning to rest), so only an offset well before t_end
# (end_drift_s below minus this) flags the end.
END_EARLY_MAX_S = 2.0
MIN_COVERAGE = 0.5  # both_hands: a hand tracked in less of the span than this cannot be judged
SNAP_WINDOW_S = 2.0  # refinement moves a boundary at most this far


def _hands(actor: str) -> tuple[str, ...]:
    return {"left_hand": ("left",), "right_hand": ("right",), "both_hands": ("left", "right")}.get(
        actor, ("left", "right")
    )


def actor_agreement(kin: Kinematics, actor: str, t0: float, t1: float) -> float | None:
    if actor == Actor.PERSON.value:
        return None
    e = {h: kin.path_length(h, t0, t1) for h in ("left", "right")}
    total = e["left"] + e["right"]
    if total < MIN_MOTION_M:
        return None
    if actor == Actor.BOTH_HANDS.value:
        if min(_coverage(kin, f"{h}_hand", t0, t1) for h in ("left", "right")) < MIN_COVERAGE:
            return None  # a hand out of view has no measured motion, not no motion
        return float(min(1.0, 2 * min(e.values()) / total))
    return float(e[_hands(actor)[0]] / total)


def _agrees(actor: str, agreement: float | None) -> bool | None:
    if agreement is None:
        return None
    return agreement >= (BOTH_BALANCE_MIN if actor == Actor.BOTH_HANDS.value else SINGLE_SHARE_MIN)


def kinematic_actor(kin: Kinematics, t0: float, t1: float) -> str:
    """The actor the motion says: the hand doing most of it, or both when balanced."""
    e = {h: kin.path_length(h, t0, t1) for h in ("left", "right")}
    total = e["left"] + e["right"]
    if total < MIN_MOTION_M:
        return Actor.PERSON.value
    if 2 * min(e.values()) / total >= BOTH_BALANCE_MIN and max(e.values()) / total < SINGLE_SHARE_MIN:
        return Actor.BOTH_HANDS.value
    return Actor.LEFT_HAND.value if e["left"] > e["right"] else Actor.RIGHT_HAND.value


def _nearest(events: list[float], t: float) -> float | None:
    if not events:
        return None
    arr = np.asarray(events)
    return float(arr[np.argmin(np.abs(arr - t))] - t)


def _coverage(kin: Kinematics, actor: str, t0: float, t1: float) -> float:
    sel = (kin.t >= t0) & (kin.t <= t1)
    if not sel.any():
        return 0.0
    vis = [kin.hands[h].visible[sel] for h in _hands(actor)]
    seen = np.logical_or.reduce(vis) if actor == Actor.PERSON.value else np.logical_and.reduce(vis)
    return float(seen.mean())


def score_primitives(
    primitives: list[Primitive],
    frames: HandFrames,
    objects: list[ObjectTrack] | None = None,
    camera_to_world: np.ndarray | None = None,
    *,
    refine: bool = True,
    kin: Kinematics | None = None,
) -> list[PrimitiveScore]:
    """One score row per primitive of one recording (frames: the whole recording)."""
    kin = kin or hand_kinematics(frames, objects, camera_to_world)
    # Judging: unmerged runs (two actions of one hand separated by a short pause are two onsets).
    # Snapping: the segmentation's merged segments (a pause inside an action is no new start).
    segs = {h: kin.segments(h, merge_gap_s=0.0) for h in ("left", "right")}
    merged = {h: kin.segments(h) for h in ("left", "right")}
    rows = []
    for p in primitives:
        hands = _hands(p.actor)
        onsets = [s for h in hands for s, _ in segs[h]]
        offsets = [e for h in hands for _, e in segs[h]]
        agreement = actor_agreement(kin, p.actor, p.t_start, p.t_end)
        ok = _agrees(p.actor, agreement)
        person = p.actor == Actor.PERSON.value  # names no hand: no onset to compare with
        d0 = None if person else _nearest(onsets, p.t_start)
        d1 = None if person else _nearest(offsets, p.t_end)
        bounds_ok = (
            None if d0 is None or d1 is None else abs(d0) <= ONSET_DRIFT_MAX_S and d1 >= -END_EARLY_MAX_S
        )
        t0, t1, actor = p.t_start, p.t_end, str(p.actor)
        if refine and not person:
            if ok is False:
                actor = kinematic_actor(kin, p.t_start, p.t_end)
            # Only a span the check flags (or whose actor changed) moves: a good one stays put.
            if bounds_ok is False or actor != p.actor:
                new_hands = _hands(actor)  # snap to the motion of the hand that really acts
                s0 = _nearest([s for h in new_hands for s, _ in merged[h]], p.t_start)
                s1 = _nearest([e for h in new_hands for _, e in merged[h]], p.t_end)
                if s0 is not None and abs(s0) <= SNAP_WINDOW_S:
                    t0 = p.t_start + s0
                if s1 is not None and abs(s1) <= SNAP_WINDOW_S:
                    t1 = p.t_end + s1
                if t1 <= t0:  # the snaps crossed: keep the original span
                    t0, t1 = p.t_start, p.t_end
        rows.append(
            PrimitiveScore(
                primitive_id=p.primitive_id,
                recording_id=p.recording_id,
                origin=p.origin,
                actor=p.actor,
                actor_agreement=None if agreement is None else round(agreement, 4),
                onset_drift_s=None if d0 is None else round(d0, 4),
                end_drift_s=None if d1 is None else round(d1, 4),
                coverage=round(_coverage(kin, p.actor, p.t_start, p.t_end), 4),
                actor_ok=ok,
                boundaries_ok=bounds_ok,
                refined=(round(t0, 4), round(t1, 4), actor)
                != (round(p.t_start, 4), round(p.t_end, 4), p.actor),
                t_start_refined=round(t0, 4),
                t_end_refined=round(t1, 4),
                actor_refined=actor,
                scorer=SCORER,
            )
        )
    return rows
