"""Every primitive, whatever its origin, checked against what the hands do; and refined.

Scores (one `PrimitiveScore` row per primitive):
- `actor_agreement`: a single hand's share of the two hands' motion in the span (wrist travel
  plus the travel of an object it holds); for `both_hands`, the quieter hand's motion over the
  mean of the two (1 = equal). Null for `person`, or when neither hand moves at all.
- `onset_drift_s`: the acting hand's motion onset minus t_start, signed (positive: the motion
  starts after the span does). The acting hand is the named one unless the actor check
  contradicts it (then the refined actor), so a wrong actor is not also a boundary error. When
  the primitive names a tracked object, the onset is the start of the reach toward it
  (`reach_onset`); otherwise the nearest onset of the hand's activity runs.
- `end_drift_s`: the nearest offset of the acting hand's activity runs minus t_end (reported
  only: the hand keeps moving after an action as it returns, so the end is not judged).
- `coverage`: share of the span's frames in which the actor's wrist is tracked.
- `actor_ok`: the agreement threshold, corrected by two pieces of evidence when the primitive
  names a tracked object: (1) a contradicted single hand that holds the object near the span
  while the other hand does not is right; (2) a contradicted actor whose own reach toward the
  object starts away from t_start (and the other hand's reach does not start at t_start) is
  judged over the span moved onto that reach: a shifted span can hold the other hand's action.
- `boundaries_ok`: |onset_drift_s| <= ONSET_DRIFT_MAX_S.

The reach (`reach_onset`): the fingertips' arrival at the object (within `REACH_END_M`, the
midpoint of both hands' fingertips for `both_hands`) nearest the span; the wrist's last stop
before it (the hand halts at the object while the fingers close); then the latest wrist-speed
onset before that stop from which the wrist travels at least `REACH_MIN_M` while the object is
still (carrying moves the object too, so a carry is no reach), within `REACH_MAX_S`. Onsets are
the foot of each rise of the speed over its threshold and dips between two motions (a hand
going straight from one motion into the next stops only for an instant).

Refinement (`refine=True`, the default): the actor becomes the one the evidence says when
`actor_ok` is false (the single hand holding the object, else the kinematic actor); when
`boundaries_ok` is false or the actor changed, the start moves to the reach onset (or the
nearest onset of the merged segments) and the end to the nearest offset of the merged segments,
each within `SNAP_WINDOW_S`. The primitive's own row is never changed: the refined values sit
beside the scores.
"""

from __future__ import annotations

import numpy as np

from openego_assets.annotation.base import ObjectTrack
from openego_assets.annotation.kinematics import (
    EDGE_LEVEL,
    OFF_LEVEL,
    SPEED_ON_MPS,
    Kinematics,
    hand_kinematics,
)
from openego_assets.recording import HandFrames
from schemas.records import Primitive, PrimitiveScore
from schemas.sources import Actor

SCORER = "scoring:v2"
SINGLE_SHARE_MIN = 0.6  # a named single hand must do at least this share of the motion
BOTH_BALANCE_MIN = 0.3  # both_hands: the quieter hand does at least 15% of the motion (bimanual actions are often asymmetric)
MIN_MOTION_M = 0.02  # less total travel than this in the span: nothing to judge the actor by
ONSET_DRIFT_MAX_S = 0.4  # |onset_drift_s| above this flags the span's boundaries
MIN_COVERAGE = 0.5  # both_hands: a hand tracked in less of the span than this cannot be judged
SNAP_WINDOW_S = 2.0  # refinement moves a boundary at most this far
GRASP_M = 0.02  # fingertip centroid this close to the named object: the hand holds it
REACH_END_M = 0.03  # the reach has arrived once the fingertips are this close to the object
# A grasp this far outside the span still belongs to it (an off span keeps part of its action;
# farther away it is more likely a neighbouring action on the same object).
GRASP_WINDOW_S = 1.0
REACH_MIN_M = 0.02  # wrist travel (object still) from a reach's onset to its stop at the object
STOP_NEAR_GRASP_S = 0.15  # the wrist's stop at the object may come this long after the fingertips arrive
REACH_MAX_S = 1.5  # a reach is not longer than this
# A wrist-speed dip below ONSET_RATIO of the peak within ONSET_PEAK_S after (before) it starts
# (ends) a motion.
ONSET_RATIO = 0.5
ONSET_PEAK_S = 0.4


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


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[(first, last)] index runs where `mask` is true."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    return [(int(a), int(b) - 1) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def _grip_distance(kin: Kinematics, actor: str, obj: str) -> np.ndarray:
    """(T,) distance of the actor's fingertip centroid (both hands: their midpoint) to `obj`."""
    g = np.mean([kin.hands[h].grip_point for h in _hands(actor)], axis=0)
    with np.errstate(invalid="ignore"):
        return np.nan_to_num(np.linalg.norm(g - kin.objects[obj], axis=1), nan=np.inf)


def _grasps(
    kin: Kinematics, actor: str, obj: str, t0: float, t1: float, radius_m: float = 0.0
) -> list[tuple[int, int]]:
    """Runs of frames in which the actor's fingertips are within `radius_m` (default GRASP_M) of
    `obj`, near the span [t0, t1]."""
    near = _grip_distance(kin, actor, obj) <= (radius_m or GRASP_M)
    return [
        (a, b) for a, b in _runs(near) if kin.t[b] >= t0 - GRASP_WINDOW_S and kin.t[a] <= t1 + GRASP_WINDOW_S
    ]


def _speed_onsets(kin: Kinematics, actor: str) -> list[int]:
    """Frames where a wrist starts to move: from rest (speed crossing its onset threshold) or
    from a dip (a hand going straight from one motion into the next stops only for an instant)."""
    t = kin.t
    if len(t) < 3:
        return []
    wn = max(1, int(round(ONSET_PEAK_S / float(np.median(np.diff(t))))))
    out: set[int] = set()
    for h in _hands(actor):
        raw = kin.hands[h].speed
        tracked = np.isfinite(raw)
        s = np.nan_to_num(raw) / SPEED_ON_MPS
        for i in range(1, len(t) - 1):
            if not tracked[i - 1 : i + 2].all():
                continue  # a hand coming back into view is not a motion onset
            if s[i] <= s[i - 1] and s[i] <= s[i + 1]:
                peak = s[i + 1 : i + 1 + wn].max()
                if peak >= 1.0 and s[i] < ONSET_RATIO * peak:
                    out.add(i)
        moving = False
        for i in range(len(t)):
            if s[i] >= 1.0 and not moving:
                k = i  # the foot of the rise: back while the speed keeps falling, down to rest level
                while k > 0 and tracked[k - 1] and s[k] >= EDGE_LEVEL and s[k - 1] <= s[k]:
                    k -= 1
                out.add(k)
            moving = s[i] >= OFF_LEVEL if moving else s[i] >= 1.0
    return sorted(out)


def _speed_stops(kin: Kinematics, actor: str) -> list[int]:
    """Frames where a moving wrist comes to a stop: a speed dip below ONSET_RATIO of the peak
    just before it (within ONSET_PEAK_S), that peak being a real motion."""
    t = kin.t
    if len(t) < 3:
        return []
    wn = max(1, int(round(ONSET_PEAK_S / float(np.median(np.diff(t))))))
    sp = np.mean([np.nan_to_num(kin.hands[h].speed) for h in _hands(actor)], axis=0) / SPEED_ON_MPS
    out = []
    for i in range(1, len(t) - 1):
        if sp[i] <= sp[i - 1] and sp[i] <= sp[i + 1]:
            peak = sp[max(0, i - wn) : i].max()
            if peak >= 1.0 and sp[i] < ONSET_RATIO * peak:
                out.append(i)
    return out


def grasp_evidence(
    kin: Kinematics, obj: str | None, t0: float, t1: float
) -> dict[str, list[tuple[int, int]]]:
    """Per actor (left_hand, right_hand, both_hands), its grasps of `obj` near the span."""
    if obj is None or obj not in kin.objects:
        return {}
    found = {
        a: _grasps(kin, a, obj, t0, t1)
        for a in (Actor.LEFT_HAND.value, Actor.RIGHT_HAND.value, Actor.BOTH_HANDS.value)
    }
    return {a: r for a, r in found.items() if r}


class _Events:
    """Wrist onsets and stops per actor of one recording, computed once (a recording has many
    primitives)."""

    def __init__(self, kin: Kinematics) -> None:
        self.kin = kin
        self._onsets: dict[str, np.ndarray] = {}
        self._stops: dict[str, np.ndarray] = {}

    def onsets(self, actor: str) -> np.ndarray:
        if actor not in self._onsets:
            self._onsets[actor] = np.asarray(_speed_onsets(self.kin, actor), int)
        return self._onsets[actor]

    def stops(self, actor: str) -> np.ndarray:
        if actor not in self._stops:
            self._stops[actor] = np.asarray(_speed_stops(self.kin, actor), int)
        return self._stops[actor]


def reach_onset(
    kin: Kinematics, actor: str, obj: str, t0: float, t1: float, events: _Events | None = None
) -> float | None:
    """Start of the actor's reach toward `obj` for the span [t0, t1] (see the module doc), or None."""
    runs = _grasps(kin, actor, obj, t0, t1, REACH_END_M)
    if not runs:
        return None
    ev = events or _Events(kin)
    t = kin.t
    a, _ = min(runs, key=lambda r: abs(t[r[0]] + t[r[1]] - t0 - t1))
    # The reach ends where the wrist stops at the object (the fingers then close on it): the
    # last stop before the fingertips arrive (within STOP_NEAR_GRASP_S after). An onset after it
    # (the carry) is no reach.
    stops = ev.stops(actor)
    stops = stops[(t[stops] <= t[a] + STOP_NEAR_GRASP_S) & (t[a] - t[stops] <= REACH_MAX_S)]
    r = int(stops[-1]) if len(stops) else a
    # Reaching moves the hand toward a still object; carrying moves both (that is no reach).
    still = kin.object_speed[obj] < EDGE_LEVEL * SPEED_ON_MPS
    dt = np.gradient(t) if len(t) > 1 else np.zeros(len(t))
    step = np.mean([np.nan_to_num(kin.hands[h].speed) for h in _hands(actor)], axis=0) * dt * still
    travel = np.concatenate([[0.0], np.cumsum(step)])  # travel[j]: frames before j
    ons = ev.onsets(actor)
    ons = ons[(ons < r) & (t[r] - t[ons] <= REACH_MAX_S)]
    ons = ons[travel[r + 1] - travel[ons] >= REACH_MIN_M]
    return float(t[ons[-1]]) if len(ons) else None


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
    events = _Events(kin)
    rows = []
    for p in primitives:
        agreement = actor_agreement(kin, p.actor, p.t_start, p.t_end)
        ok = _agrees(p.actor, agreement)
        person = p.actor == Actor.PERSON.value  # names no hand: no onset to compare with
        obj = p.objects[0] if p.objects else None
        grasped = {} if person else grasp_evidence(kin, obj, p.t_start, p.t_end)
        single = [a for a in grasped if a != Actor.BOTH_HANDS.value]
        if ok is False and p.actor in single and len(single) == 1:
            ok = True  # the named hand holds the object, the other does not: the span is off, not the actor
        tracked_obj = not person and obj is not None and obj in kin.objects
        if ok is False and tracked_obj:
            # A shifted span can hold the other hand's action: when the named hand reaches for the
            # named object nearby, judge the actor over the span moved onto that reach.
            named_reach = reach_onset(kin, str(p.actor), str(obj), p.t_start, p.t_end, events)
            other = kinematic_actor(kin, p.t_start, p.t_end)
            other_reach = (
                None
                if other == Actor.PERSON.value
                else reach_onset(kin, other, str(obj), p.t_start, p.t_end, events)
            )
            aligned_other = other_reach is not None and abs(other_reach - p.t_start) <= ONSET_DRIFT_MAX_S
            if (
                named_reach is not None
                and abs(named_reach - p.t_start) > ONSET_DRIFT_MAX_S
                and not aligned_other  # the span starts where the other hand's reach does: wrong actor
            ):
                lag = named_reach - p.t_start
                moved = actor_agreement(kin, p.actor, p.t_start + lag, p.t_end + lag)
                ok = True if _agrees(p.actor, moved) else ok
        # The hand(s) that act: the named ones unless contradicted, so a wrong actor is judged once.
        actor = str(p.actor)
        if ok is False:
            actor = single[0] if len(single) == 1 else kinematic_actor(kin, p.t_start, p.t_end)
        acting = _hands(actor)
        onsets = [s for h in acting for s, _ in segs[h]]
        offsets = [e for h in acting for _, e in segs[h]]
        reach = reach_onset(kin, actor, str(obj), p.t_start, p.t_end, events) if tracked_obj else None
        d0 = None if person else (reach - p.t_start if reach is not None else _nearest(onsets, p.t_start))
        d1 = None if person else _nearest(offsets, p.t_end)
        bounds_ok = None if d0 is None else abs(d0) <= ONSET_DRIFT_MAX_S
        t0, t1 = p.t_start, p.t_end
        if refine and not person:
            # Only a span the check flags (or whose actor changed) moves: a good one stays put.
            if bounds_ok is False or actor != p.actor:
                if reach is not None and d0 is not None and abs(d0) <= SNAP_WINDOW_S:
                    # The reach says where the action starts: the whole span moves with it.
                    t0, t1 = p.t_start + d0, p.t_end + d0
                else:
                    s0 = _nearest([s for h in acting for s, _ in merged[h]], p.t_start)
                    s1 = _nearest([e for h in acting for _, e in merged[h]], p.t_end)
                    if s0 is not None and abs(s0) <= SNAP_WINDOW_S:
                        t0 = p.t_start + s0
                    if s1 is not None and abs(s1) <= SNAP_WINDOW_S:
                        t1 = p.t_end + s1
                if t1 <= t0:  # the snaps crossed: keep the original span
                    t0, t1 = p.t_start, p.t_end
        else:
            actor = str(p.actor)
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
