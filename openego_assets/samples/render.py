"""Draw sample video frames from ground truth: a table, coloured objects and both hands.

Hands follow what the MediaPipe palm detector needs on drawn hands (shared docs): a forearm,
a filled palm and fingers about 0.024 m wide, all scaled by depth.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from openego_assets.samples.catalog import OBJECTS
from schemas.joints import FINGER_CHAINS

SKIN = {"left": (150, 180, 225), "right": (140, 172, 220)}
TABLE = (95, 120, 140)


def _px(p: np.ndarray, K: np.ndarray) -> tuple[int, int]:
    return int(round(K[0, 0] * p[0] / p[2] + K[0, 2])), int(round(K[1, 1] * p[1] / p[2] + K[1, 2]))


def _width_px(meters: float, z: float, K: np.ndarray) -> int:
    return max(1, int(round(K[0, 0] * meters / max(z, 1e-3))))


def draw_hand(img: np.ndarray, joints: np.ndarray, K: np.ndarray, color=(140, 172, 220)) -> None:
    """Draw one hand (21, 3) camera-frame joints (all finite, z > 0) onto img in place."""
    if not np.isfinite(joints).all() or (joints[:, 2] <= 0.05).any():
        return
    wrist = joints[0]
    mid = joints[9]
    elbow = wrist - 2.6 * (mid - wrist)
    elbow[2] = max(elbow[2], 0.08)
    cv2.line(img, _px(elbow, K), _px(wrist, K), color, _width_px(0.055, wrist[2], K), cv2.LINE_AA)
    palm = np.array([_px(joints[i], K) for i in (0, 1, 5, 9, 13, 17)], np.int32)
    cv2.fillConvexPoly(img, cv2.convexHull(palm), color, cv2.LINE_AA)
    for chain in FINGER_CHAINS.values():
        pts = [joints[0] if chain[0] == 1 else joints[chain[0]]] + [joints[c] for c in chain]
        for a, b in zip(pts[:-1], pts[1:], strict=True):
            w = _width_px(0.024, 0.5 * (a[2] + b[2]), K)
            cv2.line(img, _px(a, K), _px(b, K), color, w, cv2.LINE_AA)
    shade = tuple(int(c * 0.75) for c in color)
    for i in range(1, 21):
        cv2.circle(img, _px(joints[i], K), max(1, _width_px(0.004, joints[i][2], K)), shade, -1, cv2.LINE_AA)


def draw_object(img: np.ndarray, name: str, pos: np.ndarray, K: np.ndarray) -> None:
    if not np.isfinite(pos).all() or pos[2] <= 0.05:
        return
    color, shape = OBJECTS.get(name, ((128, 128, 128), "box"))
    c = _px(pos, K)
    r = _width_px(0.035, pos[2], K)
    if shape == "circle":
        cv2.circle(img, c, r, color, -1, cv2.LINE_AA)
    elif shape == "bar":
        cv2.rectangle(img, (c[0] - 2 * r, c[1] - r // 3), (c[0] + 2 * r, c[1] + r // 3), color, -1)
    else:
        cv2.rectangle(img, (c[0] - r, c[1] - r), (c[0] + r, c[1] + r), color, -1)


def render_frame(
    K: np.ndarray,
    width: int,
    height: int,
    left: np.ndarray | None,
    right: np.ndarray | None,
    objects: dict[str, np.ndarray] | None = None,
) -> np.ndarray:
    """One BGR frame: table, objects (name -> (3,) camera-frame position), then the hands."""
    img = np.empty((height, width, 3), np.uint8)
    img[:] = TABLE
    for name, pos in (objects or {}).items():
        draw_object(img, name, pos, K)
    # Nearer hand last, so it occludes the farther one.
    hands = [(h, j) for h, j in (("left", left), ("right", right)) if j is not None]
    hands.sort(key=lambda hj: -float(np.nanmean(hj[1][:, 2])) if np.isfinite(hj[1]).any() else 0.0)
    for h, j in hands:
        draw_hand(img, j, K, SKIN[h])
    return img


def write_video(path: str | Path, frames: list[np.ndarray] | np.ndarray, fps: float) -> Path:
    """Write BGR frames to an MP4 (mp4v), via a temporary name then rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".tmp" + path.suffix)
    h, w = frames[0].shape[:2]
    vw = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), float(fps), (w, h))
    if not vw.isOpened():
        raise RuntimeError(f"{path}: OpenCV could not open an MP4 writer")
    for f in frames:
        vw.write(f)
    vw.release()
    tmp.replace(path)
    return path


def render_recording_video(truth, path: str | Path) -> Path:
    """Render the whole ground-truth recording (motion.generate_recording output) to an MP4."""
    rec, ex = truth.recording, truth.extras
    K = np.asarray(ex["K"])
    frames = []
    for i in range(rec.num_frames):
        objs = {nm: tr[i] for nm, tr in ex["objects"].items()}
        left = ex["left_joints_full"][i] if truth.frames.left_visible[i].any() else None
        right = ex["right_joints_full"][i] if truth.frames.right_visible[i].any() else None
        frames.append(render_frame(K, rec.width, rec.height, left, right, objs))
    return write_video(path, frames, rec.fps)
