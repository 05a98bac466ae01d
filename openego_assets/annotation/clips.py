"""Clips of warehouse recordings for an annotator: one `ClipInput` per recording (its whole span).

Joints come from `hand_frames`, existing labels from `primitives`, and a few video frames from the
recording's `video_uri` when it is a local file (else none: an annotator must cope without).
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pyarrow.compute as pc

from openego_assets import warehouse
from openego_assets.annotation.base import AnnotatorError, ClipInput, VideoFrame
from schemas.records import Primitive, Recording


def video_frames(uri: str | None, times_s: list[float]) -> list[VideoFrame]:
    """RGB frames of a local video at (about) `times_s`; [] when there is no local video."""
    if not uri or "://" in uri or not Path(uri).is_file():
        return []
    cap = cv2.VideoCapture(uri)
    try:
        if not cap.isOpened():
            raise AnnotatorError(f"{uri}: cannot open the video")
        out = []
        for t in times_s:
            cap.set(cv2.CAP_PROP_POS_MSEC, t * 1000.0)
            ok, bgr = cap.read()
            if ok:
                out.append(VideoFrame(float(t), cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)))
        return out
    finally:
        cap.release()


def recording_clips(
    data_dir: str | Path, source: str, recording_id: str | None = None, *, num_video_frames: int = 8
) -> Iterator[ClipInput]:
    """One clip per recording of `source` (or only `recording_id`), in recording-id order."""
    recs = warehouse.read_table(data_dir, "recordings", [source])
    if recording_id is not None:
        recs = recs.filter(pc.equal(recs["recording_id"], recording_id))
        if recs.num_rows == 0:
            raise KeyError(f"no recording {recording_id!r} in source {source!r} of {data_dir}")
    prims = warehouse.read_table(data_dir, "primitives", [source])
    frames = warehouse.read_table(data_dir, "hand_frames", [source])
    for row in sorted(recs.to_pylist(), key=lambda r: r["recording_id"]):
        rec = Recording(**row)
        rid = rec.recording_id
        mine = frames.filter(pc.equal(frames["recording_id"], rid))
        hand = warehouse.hand_frames_from_arrow(mine.sort_by("frame_index"))
        existing = [Primitive(**p) for p in prims.filter(pc.equal(prims["recording_id"], rid)).to_pylist()]
        t_end = float(rec.duration_s)
        times = np.linspace(0.0, t_end, num_video_frames + 2)[1:-1].tolist()  # inside, off the ends
        yield ClipInput(
            recording=rec,
            frames=hand,
            t_start=0.0,
            t_end=t_end,
            existing=existing,
            video_frames=video_frames(rec.video_uri, times),
        )
