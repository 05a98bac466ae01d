"""Ground truth for every sample writer: human hands whose motion follows the primitives.

Hands are built by forward kinematics from anatomical bone lengths (schemas.joints), so bone
lengths are constant over a recording. Each primitive moves its actor's hand(s) toward its
object (reach, grasp, act, release); the other hand idles. Hands and objects live in a world
frame far from the camera frame, and the camera moves (head motion), so a reader that forgets
the extrinsics, or inverts them, is wrong by decimeters.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from openego_assets.recording import HandFrames, RecordingData, make_recording
from openego_assets.samples.catalog import TASKS, VERBS
from openego_assets.transforms.geometry import project_pinhole, rigid
from schemas.joints import NUM_JOINTS, REFERENCE_BONE_LENGTHS_M
from schemas.records import Primitive
from schemas.sources import Origin, recording_id

# --- hand kinematics -------------------------------------------------------------------------

_FINGER_LATERAL = {"index": -0.024, "middle": -0.003, "ring": 0.016, "little": 0.032}  # right hand, m
_FINGER_SPREAD_DEG = {"index": -7.0, "middle": -1.0, "ring": 4.0, "little": 10.0}


def _rot_x(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1), np.stack([z, s, c], -1)], -2)


def _rot_y(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2)


def _normalize(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def hand_local_joints(grip: np.ndarray, scale: float = 1.0, side: str = "right") -> np.ndarray:
    """(T, 21, 3) joints in the hand frame (x lateral, y out of the palm, z along the fingers).

    `grip` (T,) in [0, 1]: 0 open flat hand, 1 closed grasp. The left hand is the mirror image.
    """
    g = np.asarray(grip, np.float64)[:, None]
    t = g.shape[0]
    out = np.zeros((t, NUM_JOINTS, 3))
    L = {k: v * scale for k, v in REFERENCE_BONE_LENGTHS_M.items()}
    # Thumb: from the wrist out to the CMC, then a chain that opposes toward the index as it closes.
    cmc_dir = _normalize(np.array([-0.62, 0.22, 0.75]))
    out[:, 1] = cmc_dir * L["thumb_cmc"]
    base = np.broadcast_to(_normalize(np.array([-0.55, 0.15, 0.82])), (t, 3))
    close = np.array([0.55, 0.45, 0.05])
    prev = out[:, 1]
    for k, name in enumerate(("thumb_mcp", "thumb_ip", "thumb_tip")):
        d = _normalize(base + (0.15 + 0.6 * g) * (k + 1) / 3 * close)
        prev = prev + d * L[name]
        out[:, 2 + k] = prev
    flex_max = np.deg2rad([65.0, 85.0, 55.0])
    flex_rest = np.deg2rad([8.0, 12.0, 8.0])
    for f, finger in enumerate(("index", "middle", "ring", "little")):
        j0 = 5 + 4 * f
        a = _FINGER_LATERAL[finger] * scale
        lm = L[f"{finger}_mcp"]
        out[:, j0] = np.array([a, 0.0, np.sqrt(lm**2 - a**2)])
        spread = _rot_y(np.full(t, np.deg2rad(_FINGER_SPREAD_DEG[finger])) * (1 - 0.6 * g[:, 0]))
        angle = np.zeros(t)
        prev = out[:, j0]
        for k, seg in enumerate(("pip", "dip", "tip")):
            angle = angle + flex_rest[k] + flex_max[k] * g[:, 0]
            d = np.einsum("tij,tj->ti", spread @ _rot_x(angle), np.array([0.0, 0.0, 1.0])[None].repeat(t, 0))
            prev = prev + d * L[f"{finger}_{seg}"]
            out[:, j0 + 1 + k] = prev
    if side == "left":
        out[..., 0] *= -1.0
    return out


def hand_orientation(yaw: np.ndarray, pitch: np.ndarray) -> np.ndarray:
    """(T, 3, 3) hand-to-camera rotation: palm down toward the table, fingers away from the viewer."""
    # At yaw = pitch = 0 the fingers point forward and a little up the image, the palm faces down.
    z = _normalize(np.array([0.0, -0.35, 1.0]))
    y = _normalize(np.array([0.0, 1.0, 0.35]))
    x = np.cross(y, z)
    r0 = np.stack([x, y, z], axis=1)
    return r0[None] @ _rot_x(pitch) @ _rot_y(yaw)


# --- trajectories ----------------------------------------------------------------------------


def _min_jerk(s: np.ndarray) -> np.ndarray:
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10 - 15 * s + 6 * s**2)


def _keyframe_track(times: list[float], values: list[np.ndarray], t: np.ndarray) -> np.ndarray:
    """Piecewise minimum-jerk interpolation through (time, value) keyframes."""
    order = np.argsort(times, kind="stable")
    kt = np.asarray(times)[order]
    kv = np.asarray(values, np.float64)[order]
    idx = np.clip(np.searchsorted(kt, t, side="right") - 1, 0, len(kt) - 1)
    nxt = np.clip(idx + 1, 0, len(kt) - 1)
    span = np.maximum(kt[nxt] - kt[idx], 1e-9)
    s = _min_jerk(np.where(nxt > idx, (t - kt[idx]) / span, 0.0))
    shape = (-1,) + (1,) * (kv.ndim - 1)
    return kv[idx] + (kv[nxt] - kv[idx]) * s.reshape(shape)


@dataclass
class SceneObject:
    name: str
    position: np.ndarray  # (3,) world-at-t0 == camera frame at t0, meters


def _axis_angle(axis, angle: float) -> np.ndarray:
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


# A fixed world frame far from the camera's: 1.6 m up, rotated, shifted (think ARKit/HoloLens world).
WORLD_FROM_START = rigid(_axis_angle([0.3, 1.0, 0.2], 2.1), np.array([1.2, 1.6, -0.8]))


def default_intrinsics(width: int, height: int) -> np.ndarray:
    f = 0.8 * width
    return np.array([[f, 0.0, width / 2 - 0.5], [0.0, f, height / 2 - 0.5], [0.0, 0.0, 1.0]])


@dataclass
class _Script:
    """Keyframes of one recording: wrists and grip per hand, objects, head yaw; and its primitives."""

    hands: dict[str, dict[str, list]]
    objects: dict[str, dict[str, list]]
    look: dict[str, list]
    primitives: list[Primitive]


def _place_objects(rng: np.random.Generator, names: list[str]) -> dict[str, SceneObject]:
    """Objects on a table ~0.45 m in front of and below the eye, left to right."""
    xs = np.linspace(-0.16, 0.16, len(names)) + rng.normal(0, 0.015, len(names))
    rng.shuffle(xs)
    return {
        nm: SceneObject(nm, np.array([x, 0.09 + rng.normal(0, 0.01), 0.52 + rng.normal(0, 0.03)]))
        for nm, x in zip(names, xs, strict=True)
    }


def _grasp_offsets(scale: float) -> dict[str, np.ndarray]:
    """Per hand, the closed grip's thumb/index/middle tip centroid relative to the wrist."""
    out = {}
    for h in ("left", "right"):
        g = np.array([0.85])
        tips = np.einsum(
            "tij,tkj->tki", hand_orientation(np.zeros(1), 0.15 * g - 0.05), hand_local_joints(g, scale, h)
        )
        out[h] = tips[0, [4, 8, 12]].mean(axis=0)  # thumb, index and middle tips
    return out


def _moved_position(
    rng: np.random.Generator, verb: str, pos: np.ndarray, hand: str, both: bool
) -> np.ndarray:
    """Where a manipulation leaves the object at `pos`."""
    if both:
        return pos + np.array([0.0, -0.08, 0.0])
    if verb == "push":
        return pos + np.array([0.09 if hand == "right" else -0.09, 0.0, 0.02])
    if verb == "place":
        return np.array([np.clip(pos[0] + rng.uniform(-0.08, 0.08), -0.2, 0.2), pos[1], pos[2] - 0.05])
    if verb == "pick_up":
        return pos + np.array([0.0, -0.1, -0.04])
    return pos + np.array([0.0, -0.03, 0.0])


def _script_manipulation(
    script: _Script,
    hands: list[str],
    obj: str,
    pos: np.ndarray,
    moved: np.ndarray,
    t0: float,
    t1: float,
    slot: float,
    duration_s: float,
    rest: dict[str, np.ndarray],
    grasp_offset: dict[str, np.ndarray],
) -> None:
    """Keyframes of `hands` reaching `obj`, closing, moving it to `moved`, letting go, drifting back."""
    ta, tg, tm, tr = (t0 + f * (t1 - t0) for f in (0.35, 0.5, 0.85, 1.0))
    for h in hands:
        keys = script.hands[h]
        lateral = 0.0 if len(hands) == 1 else (-0.07 if h == "left" else 0.07)
        # Wrist placed so the closed fingertips, not the wrist, end at the object.
        off = np.array([lateral, -0.01, 0.0]) - grasp_offset[h]
        keys["t"] += [t0, ta, tg, tm, tr]
        keys["p"] += [
            keys["p"][-1],
            pos + off,
            pos + off,
            moved + off,
            moved + off + np.array([0, -0.01, -0.02]),
        ]
        keys["g"] += [0.15, 0.3, 0.85, 0.85, 0.2]
    script.objects[obj]["t"] += [tg, tm]
    script.objects[obj]["p"] += [pos, moved]
    # Drift back toward rest before the next primitive.
    for h in hands:
        keys = script.hands[h]
        keys["t"].append(min(t1 + 0.3 * slot, duration_s))
        keys["p"].append(0.5 * (keys["p"][-1] + rest[h]))
        keys["g"].append(0.15)


def _script_primitives(
    rng: np.random.Generator,
    rid: str,
    names: list[str],
    objects: dict[str, SceneObject],
    rest: dict[str, np.ndarray],
    grasp_offset: dict[str, np.ndarray],
    *,
    duration_s: float,
    fps: float,
    num_primitives: int | None,
    absent_hand: str | None,
    origin: str,
) -> _Script:
    """Draw the primitives (actor, verb, object, times) one slot each, and the keyframes they imply."""
    k = num_primitives or int(rng.integers(2, 9))
    k = int(np.clip(k, 1, max(1, int(duration_s // 1.2))))
    slot = duration_s / k
    script = _Script(
        hands={h: {"t": [0.0], "p": [rest[h]], "g": [0.15]} for h in ("left", "right")},
        objects={nm: {"t": [0.0], "p": [o.position]} for nm, o in objects.items()},
        look={"t": [0.0], "yaw": [0.0]},
        primitives=[],
    )
    actors_p = np.array([0.35, 0.35, 0.2, 0.1])
    if absent_hand is not None:
        actors_p = np.array([0.0, 1.0, 0.0, 0.0]) if absent_hand == "left" else np.array([1.0, 0.0, 0.0, 0.0])
    for i in range(k):
        t0 = i * slot + rng.uniform(0.1, 0.3) * slot
        t1 = min(t0 + rng.uniform(0.55, 0.7) * slot, duration_s - 1.0 / fps)
        actor = ["left_hand", "right_hand", "both_hands", "person"][rng.choice(4, p=actors_p)]
        obj = names[rng.integers(len(names))]
        pos = _keyframe_track(script.objects[obj]["t"], script.objects[obj]["p"], np.array([t0]))[0]
        if actor == "person":
            verb = "look"
            yaw = float(np.clip(-np.arctan2(pos[0], pos[2]), -0.3, 0.3))
            script.look["t"] += [t0, t0 + 0.4 * (t1 - t0), t1]
            script.look["yaw"] += [0.0, yaw, 0.0]
        else:
            both = actor == "both_hands"
            hands = ["left", "right"] if both else [actor.split("_")[0]]
            verb = "lift" if both else ["pick_up", "place", "push", "grasp"][rng.integers(4)]
            moved = _moved_position(rng, verb, pos, hands[0], both)
            _script_manipulation(script, hands, obj, pos, moved, t0, t1, slot, duration_s, rest, grasp_offset)
        hand_word = {"left_hand": "left hand", "right_hand": "right hand", "both_hands": "both hands"}.get(
            actor, "person"
        )
        script.primitives.append(
            Primitive(
                primitive_id=f"{rid}#{i}",
                recording_id=rid,
                t_start=round(float(t0), 4),
                t_end=round(float(t1), 4),
                actor=actor,
                objects=[obj],
                label=VERBS[verb].format(hand=hand_word, obj=obj),
                origin=origin,
            )
        )
    return script


def _hand_tracks(
    rng: np.random.Generator, script: _Script, rest: dict[str, np.ndarray], scale: float, t: np.ndarray
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """(T, 21, 3) joints per hand in the start frame (wrist track + tremor + posed fingers), and grips."""
    full: dict[str, np.ndarray] = {}
    grips: dict[str, np.ndarray] = {}
    for h in ("left", "right"):
        keys = script.hands[h]
        wrist = _keyframe_track(keys["t"], keys["p"], t)
        wrist = wrist + 0.004 * np.sin(
            2 * np.pi * (t[:, None] * rng.uniform(0.2, 0.5, 3) + rng.uniform(0, 1, 3))
        )
        grip = _keyframe_track(keys["t"], keys["g"], t)
        # Fingers point toward where the wrist is heading (yaw), tilt a little with the grip.
        yaw = np.clip(np.arctan2(wrist[:, 0] - rest[h][0] * 0.4, wrist[:, 2] + 0.1) * 0.6, -0.6, 0.6)
        pitch = 0.15 * grip - 0.05
        rot = hand_orientation(yaw, pitch)
        full[h] = (
            np.einsum("tij,tkj->tki", rot, hand_local_joints(grip, scale, h)) + wrist[:, None, :]
        ).astype(np.float64)
        grips[h] = grip
    return full, grips


def _head_motion(
    rng: np.random.Generator, look: dict[str, list], t: np.ndarray, camera_motion: bool
) -> np.ndarray:
    """(T, 4, 4) camera at each frame relative to its start pose: yaw toward looked-at objects, wobble."""
    if not camera_motion:
        return np.repeat(np.eye(4)[None], len(t), axis=0)
    yaw_track = _keyframe_track(look["t"], look["yaw"], t)
    wobble = 0.03 * np.sin(2 * np.pi * 0.15 * t + rng.uniform(0, 6.28))
    return np.stack(
        [
            rigid(
                _rot_y(np.array(-yw)) @ _rot_x(np.array(wb)),
                np.array([0.02 * np.sin(0.7 * ti), 0.01 * np.sin(1.1 * ti), 0.015 * np.sin(0.5 * ti)]),
            )
            for yw, wb, ti in zip(yaw_track, wobble, t, strict=True)
        ]
    )


def _start_to_camera(cam_from_start: np.ndarray, p_start: np.ndarray) -> np.ndarray:
    """(T, ..., 3) points in the start frame -> camera frame of each frame."""
    r, tr = cam_from_start[:, :3, :3], cam_from_start[:, :3, 3]
    flat = p_start.reshape(len(cam_from_start), -1, 3)
    return (np.einsum("tij,tkj->tki", r, flat) + tr[:, None, :]).reshape(p_start.shape)


def _visibility(
    rng: np.random.Generator,
    joints: np.ndarray,
    K: np.ndarray,
    width: int,
    height: int,
    occlusions: bool,
    absent: bool,
) -> np.ndarray:
    """(T, 21) visible: in front of the camera and inside the image, minus drawn dropouts/occlusions."""
    n = len(joints)
    uv = project_pinhole(joints, K)  # NaN behind the camera: not visible
    vis = (
        (joints[..., 2] > 0.05)
        & (uv[..., 0] >= 0)
        & (uv[..., 0] < width)
        & (uv[..., 1] >= 0)
        & (uv[..., 1] < height)
    )
    if occlusions:
        for _ in range(int(rng.integers(0, 3))):  # whole-hand dropouts (tracking lost)
            s = int(rng.integers(0, max(1, n - 20)))
            vis[s : s + int(rng.integers(4, 16))] = False
        for _ in range(int(rng.integers(0, 3))):  # one finger hidden behind an object
            s = int(rng.integers(0, max(1, n - 30)))
            f = int(rng.integers(0, 5))
            vis[s : s + int(rng.integers(8, 30)), 1 + 4 * f + 2 : 1 + 4 * f + 4] = False
    if absent:
        vis[:] = False
    return vis


def motion_segments(
    hands: dict[str, dict[str, list]], merge_s: float = 1e-6
) -> dict[str, list[tuple[float, float]]]:
    """Per hand, the spans over which its scripted wrist or grip changes (keyframe to keyframe).

    These are the motion-defined truth segments a derived segmentation is measured against; the
    tremor added on top of the keyframes is not motion.
    """
    out: dict[str, list[tuple[float, float]]] = {}
    for h, keys in hands.items():
        order = np.argsort(keys["t"], kind="stable")
        t = np.asarray(keys["t"], float)[order]
        p = np.asarray(keys["p"], float)[order]
        g = np.asarray(keys["g"], float)[order]
        segs: list[tuple[float, float]] = []
        for k in range(len(t) - 1):
            moves = np.linalg.norm(p[k + 1] - p[k]) > 1e-3 or abs(g[k + 1] - g[k]) > 0.01
            if not moves or t[k + 1] <= t[k]:
                continue
            if segs and t[k] - segs[-1][1] <= merge_s:
                segs[-1] = (segs[-1][0], float(t[k + 1]))
            else:
                segs.append((float(t[k]), float(t[k + 1])))
        out[h] = segs
    return out


def generate_recording(
    source: str,
    native_id: str,
    *,
    seed: int,
    duration_s: float = 12.0,
    fps: float = 30.0,
    width: int = 320,
    height: int = 240,
    task: str | None = None,
    num_primitives: int | None = None,
    absent_hand: str | None = None,
    occlusions: bool = True,
    camera_motion: bool = True,
    origin: str = Origin.RELEASE,
) -> RecordingData:
    """Camera-frame ground truth of one recording, its primitives, and the world/camera poses.

    extras: `camera_to_world` (T,4,4), `left_joints_full`/`right_joints_full` (T,21,3, no NaN),
    `objects` {name: (T,3) camera frame}, `grip` {hand: (T,)}, `K` (3,3), `motion_segments`
    {hand: [(t0, t1)]} (when each hand's script moves it: the truth a segmentation is scored on).
    """
    rng = np.random.default_rng(seed)  # one stream, drawn in a fixed order: same seed, same recording
    n = int(round(duration_s * fps))
    t = np.arange(n) / fps
    K = default_intrinsics(width, height)
    task = task or list(TASKS)[rng.integers(len(TASKS))]
    names = list(TASKS[task])
    objects = _place_objects(rng, names)
    scale = float(rng.uniform(0.92, 1.08))
    rest = {
        "left": np.array([-0.12, 0.10, 0.42]) + rng.normal(0, 0.01, 3),
        "right": np.array([0.12, 0.10, 0.42]) + rng.normal(0, 0.01, 3),
    }
    rid = recording_id(source, native_id)
    script = _script_primitives(
        rng,
        rid,
        names,
        objects,
        rest,
        _grasp_offsets(scale),
        duration_s=duration_s,
        fps=fps,
        num_primitives=num_primitives,
        absent_hand=absent_hand,
        origin=origin,
    )
    full, grips = _hand_tracks(rng, script, rest, scale, t)
    # Camera (head) motion: camera at t relative to its start pose, then the fixed world offset.
    start_from_cam = _head_motion(rng, script.look, t, camera_motion)
    cam_from_start = np.linalg.inv(start_from_cam)
    cam_full = {h: _start_to_camera(cam_from_start, full[h]) for h in full}
    obj_tracks = {
        nm: _start_to_camera(cam_from_start, _keyframe_track(v["t"], v["p"], t))
        for nm, v in script.objects.items()
    }
    visible = {
        h: _visibility(rng, cam_full[h], K, width, height, occlusions, absent_hand == h)
        for h in ("left", "right")
    }

    frames = HandFrames.from_full(t, cam_full, visible)
    rec = make_recording(
        source,
        native_id,
        task=task,
        subject=f"subject_{int(rng.integers(1, 6))}",
        environment=f"env_{int(rng.integers(1, 4))}",
        fps=fps,
        num_frames=n,
        width=width,
        height=height,
        intrinsics=K,
        camera_model=json.dumps({"model": "pinhole"}),
    )
    extras = {
        "camera_to_world": WORLD_FROM_START[None] @ start_from_cam,
        "left_joints_full": cam_full["left"].astype(np.float32),
        "right_joints_full": cam_full["right"].astype(np.float32),
        "objects": obj_tracks,
        "grip": grips,
        "K": K,
        "motion_segments": motion_segments(script.hands),
    }
    return RecordingData(recording=rec, frames=frames, primitives=script.primitives, extras=extras)


def lose_tracking(truth: RecordingData, hand: str, start: int, length: int) -> None:
    """Make sure a sample has a tracking loss: `hand` invisible (NaN) for `length` frames."""
    sel = slice(start, start + length)
    truth.frames.visible(hand)[sel] = False
    truth.frames.joints(hand)[sel] = np.nan
