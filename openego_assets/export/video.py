"""Frames of a recording's video at given times, decoded with OpenCV (BGR uint8)."""

from __future__ import annotations

import logging
from collections.abc import Iterator, Sequence
from pathlib import Path

import cv2
import numpy as np

log = logging.getLogger(__name__)


def video_frames_at(video_uri: str | None, times_s: Sequence[float]) -> Iterator[tuple[int, np.ndarray]]:
    """(position in `times_s`, BGR frame) for each time the video has a frame at or before.

    Video time 0 is recording time 0 (how every reader sets video_uri). A missing or unreadable
    video yields nothing and is logged: joints export without pictures.
    """
    if not video_uri or not times_s:
        return
    path = Path(video_uri)
    if not path.is_file():
        log.warning("%s: video not found; exporting without frames", video_uri)
        return
    cap = cv2.VideoCapture(str(path))
    try:
        fps = cap.get(cv2.CAP_PROP_FPS)
        if not cap.isOpened() or not fps or fps <= 0:
            log.warning("%s: cannot decode this video; exporting without frames", video_uri)
            return
        wanted = [(int(round(t * fps)), k) for k, t in enumerate(times_s) if t >= 0]
        wanted.sort()
        if not wanted:
            return
        cap.set(cv2.CAP_PROP_POS_FRAMES, max(0, wanted[0][0]))
        pos = int(cap.get(cv2.CAP_PROP_POS_FRAMES))
        ok, frame = cap.read()
        for target, k in wanted:
            while ok and pos < target:
                ok, frame = cap.read()
                pos += 1
            if not ok:
                return
            yield k, frame
    finally:
        cap.release()
