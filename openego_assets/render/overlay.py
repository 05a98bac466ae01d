"""Both hands' joints projected onto a recording's frame through its own camera model.

One drawing for every place people look at the data: the viewer's frame endpoint, `openego plot
clip` and the Dagster previews. Projection uses the recording's `camera_model` (HOT3D's
FisheyeRadTanThinPrism through `transforms.fisheye.project_points`) and otherwise its pinhole
`intrinsics` (distortion terms of a pinhole model are not applied). Without either nothing is
projected: a skeleton is never placed with an invented camera.

Colours are fixed so tests can find them: left-hand bones `LEFT_BGR`, right-hand bones `RIGHT_BGR`;
a joint with a value but a false mask is a hollow `HIDDEN_BGR` ring; a joint without a value
(NaN) is not drawn and is counted in the caption.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from openego_assets.transforms import fisheye
from schemas.joints import BONES

LEFT_BGR = (0, 255, 0)  # pure green: no sample object or skin has it
RIGHT_BGR = (255, 0, 255)  # magenta
HIDDEN_BGR = (170, 170, 170)
BLANK_BGR = (32, 32, 32)
HAND_BGR = {"left": LEFT_BGR, "right": RIGHT_BGR}
DEFAULT_SIZE = (640, 480)  # a blank canvas for a recording that knows no image size

Projector = Callable[[np.ndarray], np.ndarray]
log = logging.getLogger("openego.render")


def camera_kind(camera_model: str | None, intrinsics: Any) -> str | None:
    """'fisheye' or 'pinhole' (what `projector` will use), or None when nothing can project."""
    model = _model(camera_model)
    if model.get("model") == fisheye.MODEL_NAME:
        return "fisheye"
    if intrinsics is not None and len(intrinsics) == 9:
        return "pinhole"
    return None


def _model(camera_model: str | None) -> dict[str, Any]:
    if not camera_model:
        return {}
    m = json.loads(camera_model)
    return m if isinstance(m, dict) else {}


def projector(camera_model: str | None, intrinsics: Any) -> Projector | None:
    """(..., 3) camera-frame points -> (..., 2) pixels of the recording's image, NaN behind the camera."""
    kind = camera_kind(camera_model, intrinsics)
    if kind == "fisheye":
        model = _model(camera_model)
        return lambda p: fisheye.project_points(p, model)
    if kind == "pinhole":
        K = np.asarray(intrinsics, np.float64).reshape(3, 3)

        def pinhole(p: np.ndarray) -> np.ndarray:
            p = np.asarray(p, np.float64)
            with np.errstate(divide="ignore", invalid="ignore"):
                z = np.where(p[..., 2] > 0, p[..., 2], np.nan)
                u = K[0, 0] * p[..., 0] / z + K[0, 1] * p[..., 1] / z + K[0, 2]
                v = K[1, 1] * p[..., 1] / z + K[1, 2]
            return np.stack([u, v], axis=-1)

        return pinhole
    return None


@dataclass
class RecordingView:
    """What drawing needs of a `recordings` row."""

    recording_id: str
    width: int | None
    height: int | None
    camera_model: str | None
    intrinsics: list[float] | None
    video_uri: str | None

    @classmethod
    def from_row(cls, row: dict[str, Any]) -> RecordingView:
        return cls(
            row["recording_id"],
            row.get("width"),
            row.get("height"),
            row.get("camera_model"),
            row.get("intrinsics"),
            row.get("video_uri"),
        )

    @property
    def camera(self) -> str | None:
        return camera_kind(self.camera_model, self.intrinsics)

    @property
    def size(self) -> tuple[int, int]:
        if self.width and self.height and self.width > 0 and self.height > 0:
            return int(self.width), int(self.height)
        return DEFAULT_SIZE


@dataclass
class Frame:
    """One frame's hands: (21, 3) joints (NaN where no value) and (21,) masks per hand."""

    t_s: float
    joints: dict[str, np.ndarray]
    visible: dict[str, np.ndarray]


@dataclass
class DrawnFrame:
    image: np.ndarray  # BGR
    background: str  # "video" or "blank: <why>"
    notes: list[str] = field(default_factory=list)


def read_video_frame(video_uri: str | None, t_s: float) -> tuple[np.ndarray | None, str]:
    """The video frame at `t_s` (seconds from the video's start, the recordings' time base) or
    (None, why not). The reason never holds the path: API clients see it."""
    if not video_uri:
        return None, "no video for this recording"
    if not Path(video_uri).is_file():
        log.warning("video %s of a recording is missing", video_uri)
        return None, "the recording's video file is missing"
    cap = cv2.VideoCapture(str(video_uri))
    try:
        if not cap.isOpened():
            log.warning("video %s cannot be opened", video_uri)
            return None, "the recording's video cannot be decoded"
        fps = cap.get(cv2.CAP_PROP_FPS) or 0.0
        count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
        if fps <= 0:
            return None, "the recording's video has no frame rate"
        k = int(round(t_s * fps))
        if count and not 0 <= k < count:
            return None, f"t={t_s:.3f} s is outside the video ({count} frames at {fps:g} fps)"
        cap.set(cv2.CAP_PROP_POS_FRAMES, k)
        ok, img = cap.read()
        if not ok or img is None:
            return None, f"the recording's video has no frame {k}"
        return img, "video"
    finally:
        cap.release()


def _pt(uv: np.ndarray) -> tuple[int, int]:
    return int(round(float(uv[0]))), int(round(float(uv[1])))


def draw_hands(
    img: np.ndarray, frame: Frame, project: Projector, scale: tuple[float, float] = (1.0, 1.0)
) -> list[str]:
    """Draw both skeletons onto `img` in place; returns caption notes (joints without a value)."""
    h, w = img.shape[:2]
    thick = max(1, round(min(w, h) / 160))
    notes = []
    for hand in ("left", "right"):
        joints = np.asarray(frame.joints[hand], np.float64)
        vis = np.asarray(frame.visible[hand], bool)
        has_value = np.isfinite(joints).all(axis=1)
        uv = project(joints) * np.asarray(scale)
        ok = has_value & np.isfinite(uv).all(axis=1) & (np.abs(uv) < 1e5).all(axis=1)
        color = HAND_BGR[hand]
        for a, b in BONES:
            if ok[a] and ok[b] and vis[a] and vis[b]:
                cv2.line(img, _pt(uv[a]), _pt(uv[b]), color, thick, cv2.LINE_AA)
        for j in np.flatnonzero(ok):
            if vis[j]:
                cv2.circle(img, _pt(uv[j]), thick + 1, color, -1, cv2.LINE_AA)
            else:  # a value the source marks as not visible: shown, but as such
                cv2.circle(img, _pt(uv[j]), thick + 2, HIDDEN_BGR, 1, cv2.LINE_AA)
        missing = int((~has_value).sum())
        if missing:
            notes.append(f"{hand}: {missing}/21 joints without a value")
    return notes


def render_frame(rec: RecordingView, frame: Frame, *, overlay: bool = True) -> DrawnFrame:
    """The recording's video frame at `frame.t_s` (or a blank canvas of its size, saying why) with
    both hands drawn when `overlay`."""
    video, why = read_video_frame(rec.video_uri, frame.t_s)
    width, height = rec.size
    if video is None:
        img = np.full((height, width, 3), BLANK_BGR, np.uint8)
        background = f"blank: {why}"
    else:
        img, background = video, "video"
    notes: list[str] = []
    if overlay:
        project = projector(rec.camera_model, rec.intrinsics)
        if project is None:
            notes.append("no camera model: joints cannot be projected")
        else:
            # The model's pixels are the recording's width x height; a video of another size is scaled.
            scale = (img.shape[1] / width, img.shape[0] / height)
            notes += draw_hands(img, frame, project, scale)
    return DrawnFrame(img, background, notes)


def caption(img: np.ndarray, lines: list[str]) -> np.ndarray:
    """`img` with a dark band of text lines under it (a new array)."""
    h, w = img.shape[:2]
    size = max(0.35, w / 900)
    line_h = int(22 * size / 0.5)
    band = np.full((line_h * max(1, len(lines)) + 6, w, 3), 16, np.uint8)
    for i, text in enumerate(lines):
        y = line_h * (i + 1) - 4
        cv2.putText(band, text, (4, y), cv2.FONT_HERSHEY_SIMPLEX, size, (235, 235, 235), 1, cv2.LINE_AA)
    return np.vstack([img, band])


def encode_image(img: np.ndarray, ext: str) -> bytes:
    ok, buf = cv2.imencode(f".{ext}", img, [cv2.IMWRITE_JPEG_QUALITY, 92] if ext == "jpg" else [])
    if not ok:
        raise RuntimeError(f"OpenCV could not encode a {img.shape} image as {ext}")
    return buf.tobytes()
