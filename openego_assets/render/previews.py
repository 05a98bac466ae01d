"""Small pictures of one source's freshly ingested data (for the Dagster asset metadata):
a few frames with the skeleton drawn, the per-joint visibility and the quarantine as bar charts."""

from __future__ import annotations

import io
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa

from openego_assets.render import clip_data, overlay, sheet
from schemas.joints import JOINT_NAMES

PREVIEW_RECORDINGS = 3  # frames per source and materialization: cheap, whatever the source's size
THUMB_WIDTH = 320


@dataclass
class PreviewFrame:
    recording_id: str
    t_s: float
    background: str
    jpeg: bytes


def overlay_frames(data_dir: str | Path, source: str, recordings: pa.Table, k: int = PREVIEW_RECORDINGS):
    """One frame (the one with the most visible joints) of up to `k` recordings, those with a video first."""
    rows = sorted(recordings.to_pylist(), key=lambda r: (r.get("video_uri") is None, r["recording_id"]))
    out: list[PreviewFrame] = []
    for row in rows[:k]:
        table = clip_data.recording_frames(data_dir, source, row["recording_id"], -np.inf, np.inf)
        frames = clip_data.frames_of(table)
        if not frames:
            continue
        best = int(np.argmax([f.visible["left"].sum() + f.visible["right"].sum() for f in frames]))
        drawn = overlay.render_frame(overlay.RecordingView.from_row(row), frames[best])
        img = sheet.thumbnail(drawn.image, THUMB_WIDTH)
        out.append(
            PreviewFrame(
                row["recording_id"], frames[best].t_s, drawn.background, overlay.encode_image(img, "jpg")
            )
        )
    return out


def _bar_png(labels: list[str], series: dict[str, list[float]], title: str, xlabel: str) -> bytes:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(5.0, max(1.6, 0.6 + 0.09 * len(labels) * max(1, len(series)))), dpi=80)
    ax = fig.subplots()
    y = np.arange(len(labels))
    h = 0.8 / max(1, len(series))
    colors = {"left": (0.0, 0.6, 0.0), "right": (1.0, 0.0, 1.0)}
    for i, (name, vals) in enumerate(series.items()):
        ax.barh(y + i * h, vals, height=h, label=name, color=colors.get(name, (0.3, 0.45, 0.7)))
    ax.set_yticks(y + h * (len(series) - 1) / 2, labels, fontsize=6)
    ax.invert_yaxis()
    ax.set_xlabel(xlabel, fontsize=7)
    ax.set_title(title, fontsize=8)
    ax.tick_params(axis="x", labelsize=6)
    if len(series) > 1:
        ax.legend(fontsize=6)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def visibility_chart(counts: dict[str, list[int]], frames: int, source: str) -> bytes:
    """Fraction of frames in which each joint is visible, per hand, from the number of frames in
    which each is ({"left": [21 counts], "right": [...]}) out of `frames` (the ingest's per-part
    statistics: no frames are read for it)."""
    series = {h: (np.asarray(counts[h], float) / max(frames, 1)).tolist() for h in ("left", "right")}
    return _bar_png(
        list(JOINT_NAMES), series, f"{source}: joints visible ({frames} frames)", "fraction of frames"
    )


def quarantine_chart(published: int, reasons: list[str], source: str) -> bytes:
    """Recordings published vs quarantined, by reason (its first 48 characters)."""
    counts = Counter(r[:48] for r in reasons)
    labels = ["published", *counts]
    vals = [float(published), *map(float, counts.values())]
    return _bar_png(labels, {"recordings": vals}, f"{source}: {len(reasons)} quarantined", "recordings")
