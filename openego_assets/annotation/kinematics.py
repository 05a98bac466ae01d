"""What the hands do, frame by frame: the signals primitives are segmented and scored on.

Everything is in the camera frame of `HandFrames` (metres, seconds). Per hand:
- wrist speed, after filling short tracking gaps and smoothing (tracking jitter is not motion);
- grasp aperture (mean distance from the thumb tip to the index and middle tips) and its rate;
- where the source has object tracks: the speed of an object held by the hand (within
  `HOLD_DISTANCE_M` of its fingertips), so carrying counts as acting even when the wrist is slow.

`activity` is the largest of these, each divided by its onset threshold: >= 1 is moving.
Segments come from `activity` by hysteresis (on at 1, off below `OFF_LEVEL`), widened to where the
motion really starts and stops (`EDGE_LEVEL`), with short gaps merged and short blips dropped.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from openego_assets.annotation.base import ObjectTrack
from openego_assets.recording import HandFrames

HANDS = ("left", "right")
SMOOTH_S = 0.15  # moving-average window on positions before differentiating
MAX_FILL_S = 0.5  # tracking gaps up to this long are interpolated; longer ones are no motion
SPEED_ON_MPS = 0.05  # wrist speed at which a hand counts as moving (tremor and jitter stay below)
APERTURE_ON_MPS = 0.03  # grasp aperture change rate at which a hand counts as acting
OFF_LEVEL = 0.5  # hysteresis: a moving hand stops when activity falls below this
EDGE_LEVEL = 0.3  # segment edges are widened while activity stays above this
MERGE_GAP_S = 0.4  # gaps shorter than this between two segments of one hand are merged
MIN_SEGMENT_S = 0.3  # shorter segments are dropped
HOLD_DISTANCE_M = 0.1  # an object this close to the fingertips is in the hand
TIPS = (4, 8, 12)  # thumb, index and middle tips: where a grasp holds an object


def _fill_gaps(x: np.ndarray, t: np.ndarray, max_gap_s: float) -> np.ndarray:
    """(T, D) with NaN rows: rows in gaps of at most `max_gap_s` between two finite rows interpolated."""
    out = x.astype(np.float64, copy=True)
    ok = np.isfinite(out).all(axis=1)
    if ok.sum() < 2 or ok.all():
        return out
    idx = np.flatnonzero(ok)
    for a, b in zip(idx[:-1], idx[1:], strict=True):
        if b - a > 1 and t[b] - t[a] <= max_gap_s:
            w = ((t[a + 1 : b] - t[a]) / (t[b] - t[a]))[:, None]
            out[a + 1 : b] = out[a] * (1 - w) + out[b] * w
    return out


def _smooth(x: np.ndarray, t: np.ndarray, window_s: float) -> np.ndarray:
    """NaN-aware centred moving average of (T, D) rows over `window_s` (NaN rows stay NaN)."""
    if len(t) < 3:
        return x
    dt = float(np.median(np.diff(t)))
    half = max(1, int(round(window_s / dt / 2)))
    ok = np.isfinite(x).all(axis=1)
    v = np.where(ok[:, None], x, 0.0)
    c = np.concatenate([np.zeros((1, x.shape[1])), np.cumsum(v, axis=0)])
    n = np.concatenate([[0], np.cumsum(ok)])
    lo = np.clip(np.arange(len(t)) - half, 0, len(t))
    hi = np.clip(np.arange(len(t)) + half + 1, 0, len(t))
    cnt = (n[hi] - n[lo])[:, None]
    with np.errstate(invalid="ignore", divide="ignore"):
        out = (c[hi] - c[lo]) / cnt
    out[~ok] = np.nan
    return out


def _rate(x: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(T,) norm of the time derivative of (T, D) rows; NaN where it is unknown."""
    if len(t) < 2:
        return np.full(len(t), np.nan)
    d = np.gradient(x, t, axis=0)
    return np.linalg.norm(d, axis=1)


def object_positions(objects: list[ObjectTrack], t: np.ndarray) -> dict[str, np.ndarray]:
    """Each object's (T, 3) position at the frame times `t` (linear; NaN outside or untracked)."""
    out: dict[str, np.ndarray] = {}
    for o in objects:
        ts = np.asarray(o.t_s, np.float64)
        pos = np.asarray(o.position, np.float64)
        ok = np.isfinite(pos).all(axis=1) & np.isfinite(ts)
        p = np.full((len(t), 3), np.nan)
        if ok.sum() >= 2:
            inside = (t >= ts[ok][0]) & (t <= ts[ok][-1])
            for k in range(3):
                p[inside, k] = np.interp(t[inside], ts[ok], pos[ok, k])
        elif ok.sum() == 1:
            p[np.argmin(np.abs(t - ts[ok][0]))] = pos[ok][0]
        out[o.name] = p
    return out


@dataclass
class HandSignals:
    wrist: np.ndarray  # (T, 3) filled and smoothed wrist, camera frame
    grip_point: np.ndarray  # (T, 3) fingertip centroid (thumb, index, middle)
    speed: (
        np.ndarray
    )  # (T,) wrist speed, m/s (world frame when the camera poses are known), NaN where unknown
    aperture: np.ndarray  # (T,) m
    aperture_rate: np.ndarray  # (T,) m/s
    held_speed: np.ndarray  # (T,) speed of the object in the hand, 0 when none
    visible: np.ndarray  # (T,) the wrist is tracked
    activity: np.ndarray  # (T,) max of the signals over their onset thresholds, 0 where unknown


@dataclass
class Kinematics:
    """The signals of both hands of one clip, and the objects at the frame times."""

    t: np.ndarray
    hands: dict[str, HandSignals]
    objects: dict[str, np.ndarray]  # name -> (T, 3)
    object_speed: dict[str, np.ndarray]  # name -> (T,)
    camera_to_world: np.ndarray | None = None  # (T, 4, 4) when known

    def displacement(self, track: np.ndarray, sel: np.ndarray) -> np.ndarray | None:
        """Net displacement of a (T, 3) camera-frame track over the frames `sel`, in the axes of
        the camera at the first of them: head motion (known poses) does not count as motion."""
        idx = np.flatnonzero(sel & np.isfinite(track).all(axis=1))
        if len(idx) < 2:
            return None
        a, b = idx[0], idx[-1]
        if self.camera_to_world is None:
            return track[b] - track[a]
        c = self.camera_to_world
        wa = c[a, :3, :3] @ track[a] + c[a, :3, 3]
        wb = c[b, :3, :3] @ track[b] + c[b, :3, 3]
        return c[a, :3, :3].T @ (wb - wa)

    def travel(self, speed: np.ndarray, sel: np.ndarray) -> float:
        """Path length of a (T,) speed over the frames `sel` (m)."""
        if sel.sum() < 2:
            return 0.0
        return float((np.nan_to_num(speed[sel]) * np.gradient(self.t)[sel]).sum())

    def segments(self, hand: str, merge_gap_s: float | None = None) -> list[tuple[float, float]]:
        return activity_segments(self.t, self.hands[hand].activity, merge_gap_s)

    def path_length(self, hand: str, t0: float, t1: float) -> float:
        """Wrist travel plus the travel of objects held by the hand, over [t0, t1]."""
        sel = (self.t >= t0) & (self.t <= t1)
        if sel.sum() < 2:
            return 0.0
        dt = np.gradient(self.t)[sel]
        s = self.hands[hand]
        move = np.nan_to_num(s.speed[sel]) + np.nan_to_num(s.held_speed[sel])
        return float((move * dt).sum())


def _to_world(p: np.ndarray, camera_to_world: np.ndarray | None) -> np.ndarray:
    if camera_to_world is None:
        return p
    return np.einsum("tij,tj->ti", camera_to_world[:, :3, :3], p) + camera_to_world[:, :3, 3]


def hand_kinematics(
    frames: HandFrames,
    objects: list[ObjectTrack] | None = None,
    camera_to_world: np.ndarray | None = None,
) -> Kinematics:
    """Signals of both hands. With `camera_to_world` ((T, 4, 4), one per frame) speeds are taken in
    the world frame, so turning the head does not make a still hand move; without it (or when it is
    not finite everywhere) in the camera frame."""
    t = np.asarray(frames.t_s, np.float64)
    c2w = None
    if camera_to_world is not None:
        c2w = np.asarray(camera_to_world, np.float64)
        if c2w.shape != (len(t), 4, 4) or not np.isfinite(c2w).all():
            c2w = None
    objs = object_positions(objects or [], t)
    obj_speed = {
        nm: np.nan_to_num(_rate(_smooth(_fill_gaps(_to_world(p, c2w), t, MAX_FILL_S), t, SMOOTH_S), t))
        for nm, p in objs.items()
    }
    hands: dict[str, HandSignals] = {}
    for h in HANDS:
        j = np.asarray(frames.joints(h), np.float64)
        vis: np.ndarray = np.asarray(frames.visible(h), bool)
        wrist_raw = np.where(vis[:, :1], j[:, 0], np.nan)
        wrist = _smooth(_fill_gaps(wrist_raw, t, MAX_FILL_S), t, SMOOTH_S)
        tips_ok: np.ndarray = np.asarray(vis[:, list(TIPS)].all(axis=1))
        grip = np.where(tips_ok[:, None], j[:, list(TIPS)].mean(axis=1), np.nan)
        grip = _smooth(_fill_gaps(grip, t, MAX_FILL_S), t, SMOOTH_S)
        with np.errstate(invalid="ignore"):
            ap = 0.5 * (
                np.linalg.norm(j[:, 4] - j[:, 8], axis=1) + np.linalg.norm(j[:, 4] - j[:, 12], axis=1)
            )
        ap = _smooth(_fill_gaps(ap[:, None], t, MAX_FILL_S), t, SMOOTH_S)[:, 0]
        speed = _rate(_smooth(_fill_gaps(_to_world(wrist_raw, c2w), t, MAX_FILL_S), t, SMOOTH_S), t)
        ap_rate = np.abs(np.gradient(ap, t)) if len(t) > 1 else np.full(len(t), np.nan)
        held = np.zeros(len(t))
        for nm, p in objs.items():
            with np.errstate(invalid="ignore"):
                near = np.linalg.norm(p - grip, axis=1) <= HOLD_DISTANCE_M
            held = np.where(near, np.maximum(held, obj_speed[nm]), held)
        act = np.nanmax(
            np.stack([speed / SPEED_ON_MPS, ap_rate / APERTURE_ON_MPS, held / SPEED_ON_MPS]), axis=0
        ) if len(t) else np.zeros(0)  # fmt: skip
        hands[h] = HandSignals(
            wrist=wrist,
            grip_point=grip,
            speed=speed,
            aperture=ap,
            aperture_rate=ap_rate,
            held_speed=held,
            visible=vis[:, 0],
            activity=np.nan_to_num(act),
        )
    return Kinematics(t, hands, objs, obj_speed, c2w)


def activity_segments(
    t: np.ndarray, activity: np.ndarray, merge_gap_s: float | None = None
) -> list[tuple[float, float]]:
    """[(t_start, t_end)] where the hand acts: hysteresis, widened edges, gaps shorter than
    `merge_gap_s` (default MERGE_GAP_S) merged, blips dropped."""
    gap = MERGE_GAP_S if merge_gap_s is None else merge_gap_s
    n = len(t)
    runs: list[list[int]] = []
    on = False
    for i in range(n):
        a = activity[i]
        if not on and a >= 1.0:
            on = True
            runs.append([i, i])
        elif on and a < OFF_LEVEL:
            on = False
        if on:
            runs[-1][1] = i
    segs: list[list[int]] = []
    for a, b in runs:
        while a > 0 and activity[a - 1] >= EDGE_LEVEL:
            a -= 1
        while b < n - 1 and activity[b + 1] >= EDGE_LEVEL:
            b += 1
        if segs and t[a] - t[segs[-1][1]] < gap:
            segs[-1][1] = max(segs[-1][1], b)
        else:
            segs.append([a, b])
    return [(float(t[a]), float(t[b])) for a, b in segs if t[b] - t[a] >= MIN_SEGMENT_S]
