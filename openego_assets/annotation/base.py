"""The one small interface every annotator implements.

An annotator sees one clip of one recording (a time span, possibly the whole recording): the
hands' joints in the camera frame, a few video frames when the recording has a video, the object
tracks when the source has them, and the primitives that already exist there. It returns new
`Primitive` rows (validated by the schema) or raises `AnnotatorError`; it never writes anything
itself, so a failing annotator leaves the warehouse as it was.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from openego_assets.recording import HandFrames
from schemas.records import Primitive, Recording


class AnnotatorError(RuntimeError):
    """An annotator could not produce primitives for a clip (bad answer, timeout, bad input)."""


@dataclass(frozen=True)
class VideoFrame:
    t_s: float  # seconds from recording start, the clock of HandFrames.t_s
    rgb: np.ndarray  # (H, W, 3) uint8


@dataclass(frozen=True)
class ObjectTrack:
    """One object's pose over time in the camera frame (OpenCV, metres), where a source has it."""

    name: str  # a human name when the source has one (HOT3D instance.json, HO-Cap meta.yaml), else an id
    t_s: np.ndarray  # (N,) float64 seconds, the clock of HandFrames.t_s
    position: np.ndarray  # (N, 3) float32 object origin; NaN where the object is not tracked


@dataclass(frozen=True)
class ClipInput:
    recording: Recording
    frames: HandFrames  # the clip's frames only (already cut to [t_start, t_end])
    t_start: float
    t_end: float
    existing: list[Primitive] = field(default_factory=list)
    video_frames: list[VideoFrame] = field(default_factory=list)
    objects: list[ObjectTrack] = field(default_factory=list)


@runtime_checkable
class Annotator(Protocol):
    """Returns primitives for a clip; `name` goes into each primitive's origin_detail."""

    name: str

    def annotate(self, clip: ClipInput) -> list[Primitive]: ...
