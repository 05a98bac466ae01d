"""The default annotator: fine-grained primitives derived from what the hands and objects do.

Each hand's activity is segmented from its joints (openego_assets/annotation/kinematics.py);
segments of the two hands that overlap for most of the shorter one become one `both_hands`
primitive, the others stay one hand's. Gaps between segments are kept: no primitive covers a
stretch where neither hand acts. The object is the one the acting hand's fingertips come closest
to (within `OBJECT_REACH_M`), else the label describes the motion. Labels follow the paper's
style: "right hand picks up the mug_white", "left hand holds the keyboard while the right hand
moves".
"""

from __future__ import annotations

import numpy as np

from openego_assets.annotation.base import ClipInput
from openego_assets.annotation.kinematics import HANDS, Kinematics, hand_kinematics
from openego_assets.annotation.scoring import kinematic_actor
from schemas.records import Primitive
from schemas.sources import Actor, Origin

VERSION = "derived:v1"
BOTH_OVERLAP = 0.5  # two hands' segments overlapping this share of the shorter one act together
OBJECT_REACH_M = 0.08  # the acting fingertips come this close to an object: it is the object acted on
OBJECT_MOVED_M = 0.03  # an object displaced this much over the span was moved by the hand
OBJECT_TRAVEL_M = 0.05  # ... or one that travels this far, back and forth (a mouse, a wiping cloth)
HOLD_APERTURE_M = 0.06  # a still hand this closed and this near an object holds it
LIFT_M = 0.04  # vertical displacement that makes a move a lift or a put-down
WORD = {"left": "left hand", "right": "right hand"}


class DerivedAnnotator:
    """Segments the hands' activity; labels come from the object acted on or the motion."""

    name = VERSION

    def __init__(self, camera_to_world: np.ndarray | None = None):
        # The head pose per frame of the clip (when the reader has it): speeds in the world frame.
        self.camera_to_world = camera_to_world

    def annotate(self, clip: ClipInput) -> list[Primitive]:
        kin = hand_kinematics(clip.frames, clip.objects, self.camera_to_world)
        spans = _actor_spans(kin)
        rid = clip.recording.recording_id
        sources = "wrist speed, grasp aperture" + (", object poses" if kin.objects else "")
        out = []
        for i, (hands, t0, t1) in enumerate(spans):
            obj, verb = _object_and_verb(kin, hands, t0, t1)
            label = _label(kin, hands, obj, verb, t0, t1)
            actor = Actor.BOTH_HANDS if len(hands) == 2 else Actor(f"{hands[0]}_hand")
            held = _held_by_other(kin, hands, t0, t1)
            out.append(
                Primitive(
                    primitive_id=f"{rid}#derived-{i}",
                    recording_id=rid,
                    t_start=round(t0, 4),
                    t_end=round(t1, 4),
                    actor=actor.value,
                    objects=[o for o in (obj, held[1] if held else None) if o],
                    label=label,
                    origin=Origin.DERIVED.value,
                    origin_detail=f"{VERSION} segmented from {sources}",
                )
            )
        return out


def _actor_spans(kin: Kinematics) -> list[tuple[tuple[str, ...], float, float]]:
    """(hands, t0, t1) per action, in time order: overlapping segments of both hands are merged."""
    segs = {h: kin.segments(h) for h in HANDS}
    used = {h: [False] * len(segs[h]) for h in HANDS}
    out: list[tuple[tuple[str, ...], float, float]] = []
    for i, (a0, a1) in enumerate(segs["left"]):
        for j, (b0, b1) in enumerate(segs["right"]):
            overlap = min(a1, b1) - max(a0, b0)
            shorter = min(a1 - a0, b1 - b0)
            t0, t1 = min(a0, b0), max(a1, b1)
            together = not used["right"][j] and shorter > 0 and overlap >= BOTH_OVERLAP * shorter
            # Both act only if the motion is balanced too (the scoring's own rule), else one hand
            # moves while the other merely shifts: two one-hand primitives.
            if together and kinematic_actor(kin, t0, t1) == Actor.BOTH_HANDS.value:
                used["left"][i] = used["right"][j] = True
                out.append((("left", "right"), t0, t1))
                break
    for h in HANDS:
        out += [((h,), s0, s1) for k, (s0, s1) in enumerate(segs[h]) if not used[h][k]]
    return sorted(out, key=lambda x: (x[1], x[0]))


def _sel(kin: Kinematics, t0: float, t1: float) -> np.ndarray:
    return (kin.t >= t0) & (kin.t <= t1)


def _closest_object(kin: Kinematics, hand: str, sel: np.ndarray) -> tuple[str | None, float]:
    best, dist = None, np.inf
    g = kin.hands[hand].grip_point[sel]
    for nm, p in kin.objects.items():
        with np.errstate(invalid="ignore"):
            d = np.linalg.norm(p[sel] - g, axis=1)
        if np.isfinite(d).any() and np.nanmin(d) < dist:
            best, dist = nm, float(np.nanmin(d))
    return best, dist


def _object_and_verb(kin: Kinematics, hands: tuple[str, ...], t0: float, t1: float) -> tuple[str | None, str]:
    sel = _sel(kin, t0, t1)
    obj, dist = None, np.inf
    for h in hands:
        o, d = _closest_object(kin, h, sel)
        if d < dist:
            obj, dist = o, d
    if obj is not None and dist <= OBJECT_REACH_M:
        moved = kin.displacement(kin.objects[obj], sel)
        if moved is None or np.linalg.norm(moved) < OBJECT_MOVED_M:
            if kin.travel(kin.object_speed[obj], sel) >= OBJECT_TRAVEL_M:  # back and forth
                return obj, "move" if len(hands) == 2 else "moves"
            closes = _aperture_change(kin, hands[0], sel) < -0.02
            if len(hands) == 2:
                return obj, "grasp" if closes else "touch"
            return obj, "grasps" if closes else "touches"
        if moved[1] < -LIFT_M:  # camera y points down: up is negative y
            return obj, "lift" if len(hands) == 2 else "picks up"
        if moved[1] > LIFT_M:
            return obj, "put down" if len(hands) == 2 else "puts down"
        return obj, "move" if len(hands) == 2 else "moves"
    return None, _motion_verb(kin, hands, sel)


def _aperture_change(kin: Kinematics, hand: str, sel: np.ndarray) -> float:
    ap = kin.hands[hand].aperture[sel]
    ok = np.isfinite(ap)
    if ok.sum() < 2:
        return 0.0
    return float(np.nanmin(ap) - ap[ok][0])


def _motion_verb(kin: Kinematics, hands: tuple[str, ...], sel: np.ndarray) -> str:
    """No object identified: an attribute description of the motion (direction, grasp)."""
    plural = len(hands) == 2
    d = kin.displacement(kin.hands[hands[0]].wrist, sel)
    grasp = _aperture_change(kin, hands[0], sel) < -0.02
    if d is None:
        return "move" if plural else "moves"
    ax = int(np.argmax(np.abs(d)))
    direction = {
        (0, True): "to the right",
        (0, False): "to the left",
        (1, True): "downward",
        (1, False): "upward",
        (2, True): "forward",
        (2, False): "back toward the body",
    }[(ax, bool(d[ax] > 0))]
    if grasp:
        return (
            f"{'reach' if plural else 'reaches'} {direction} and {'grasp' if plural else 'grasps'} an object"
        )
    return f"{'move' if plural else 'moves'} {direction}"


def _held_by_other(kin: Kinematics, hands: tuple[str, ...], t0: float, t1: float) -> tuple[str, str] | None:
    """(other hand, object) when the hand not acting stays closed on an object through the span."""
    if len(hands) == 2:
        return None
    other = "right" if hands[0] == "left" else "left"
    sel = _sel(kin, t0, t1)
    s = kin.hands[other]
    if not s.visible[sel].any():
        return None
    obj, dist = _closest_object(kin, other, sel)
    ap = s.aperture[sel]
    if (
        obj is None
        or dist > OBJECT_REACH_M
        or not np.isfinite(ap).any()
        or np.nanmedian(ap) > HOLD_APERTURE_M
    ):
        return None
    return other, obj


def _label(kin: Kinematics, hands: tuple[str, ...], obj: str | None, verb: str, t0: float, t1: float) -> str:
    who = "both hands" if len(hands) == 2 else WORD[hands[0]]
    what = f"{who} {verb} the {obj}" if obj else f"{who} {verb}"
    held = _held_by_other(kin, hands, t0, t1)
    if held:
        other, hobj = held
        return f"{WORD[other]} holds the {hobj} while the {what}"
    return what
