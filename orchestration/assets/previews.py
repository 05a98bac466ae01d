"""Previews in the ingestion asset's metadata: overlay frames, visibility and quarantine charts.

`preview_metadata` is called once per materialization of a source. Pictures are base64 images in
Markdown (the Dagster UI shows them; nothing to serve). A preview that cannot be drawn from the
data (unreadable files, a bad video) never fails the materialization: a warning is logged and the
reason goes into the metadata. Anything else is a bug and fails loudly.
"""

from __future__ import annotations

import base64
from pathlib import Path

import cv2
import pyarrow as pa
from dagster import MetadataValue

from openego_assets.render import previews

# What bad data or files can raise while drawing; not TypeError & co. (bugs).
PREVIEW_DATA_ERRORS = (OSError, ValueError, pa.ArrowException, cv2.error)


def _img(mime: str, data: bytes, alt: str) -> str:
    return f"![{alt}](data:{mime};base64,{base64.b64encode(data).decode('ascii')})"


def preview_metadata(
    data_dir: str | Path,
    source: str,
    recordings: pa.Table,
    frame_stats: dict,
    quarantine_reasons: list[str],
    log,
) -> dict[str, dict[str, MetadataValue]]:
    """Metadata to merge per asset: {"hand_frames": {...}, "quarantine": {...}}. `frame_stats`:
    `quality.frame_stats` of the source's frames in the run (its visibility per joint)."""
    out: dict[str, dict[str, MetadataValue]] = {"hand_frames": {}, "quarantine": {}}
    try:
        shots = previews.overlay_frames(data_dir, source, recordings)
        lines = [
            f"{_img('image/jpeg', s.jpeg, s.recording_id)}\n\n`{s.recording_id}` t={s.t_s:.2f} s ({s.background})"
            for s in shots
        ]
        out["hand_frames"]["overlay_frames"] = MetadataValue.md("\n\n".join(lines) or "_no frames_")
        counts = {h: frame_stats[f"{h}_visible_per_joint"] for h in ("left", "right")}
        png = previews.visibility_chart(counts, frame_stats["rows"], source)
        out["hand_frames"]["visibility_chart"] = MetadataValue.md(_img("image/png", png, "visibility"))
    except PREVIEW_DATA_ERRORS as e:
        log.warning(f"{source}: no frame previews: {type(e).__name__}: {e}")
        out["hand_frames"]["preview_error"] = MetadataValue.text(f"{type(e).__name__}: {e}")
    try:
        png = previews.quarantine_chart(recordings.num_rows, quarantine_reasons, source)
        out["quarantine"]["quarantine_chart"] = MetadataValue.md(_img("image/png", png, "quarantine"))
    except PREVIEW_DATA_ERRORS as e:
        log.warning(f"{source}: no quarantine chart: {type(e).__name__}: {e}")
        out["quarantine"]["preview_error"] = MetadataValue.text(f"{type(e).__name__}: {e}")
    return out
