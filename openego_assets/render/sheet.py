"""A clip on one picture: a few frames with the skeleton drawn, then its wrist/fingertip trajectories."""

from __future__ import annotations

import io
from dataclasses import dataclass

import numpy as np

from openego_assets.render.clip_data import sample_indices
from openego_assets.render.overlay import Frame, RecordingView, render_frame
from openego_assets.render.trajectories import plain, plot_trajectories


@dataclass
class SheetInfo:
    """What the sheet says about the pictures beside the pixels."""

    backgrounds: list[str]
    notes: list[str]


def clip_sheet_png(
    rec: RecordingView,
    frames: list[Frame],
    title: str,
    *,
    num_frames: int = 4,
    width_px: int = 1600,
    height_px: int = 1100,
) -> tuple[bytes, SheetInfo]:
    """PNG bytes of exactly width_px x height_px (matplotlib Agg) and what was drawn on it."""
    from matplotlib.figure import Figure

    if not frames:
        raise ValueError(f"{title}: the clip has no frames to draw")
    picks = sample_indices(len(frames), num_frames)
    drawn = [render_frame(rec, frames[i]) for i in picks]
    dpi = 100
    fig = Figure(figsize=(width_px / dpi, height_px / dpi), dpi=dpi)
    grid = fig.add_gridspec(4, len(picks), height_ratios=[2.2, 1, 1, 1])
    for col, (i, d) in enumerate(zip(picks, drawn, strict=True)):
        ax = fig.add_subplot(grid[0, col])
        ax.imshow(d.image[..., ::-1], interpolation="nearest")  # BGR -> RGB, no smoothing of the bones
        ax.set_title(
            f"t={frames[i].t_s:.2f} s" + ("" if d.background == "video" else " (no video)"), fontsize=8
        )
        ax.axis("off")
    axes = [fig.add_subplot(grid[r, :]) for r in (1, 2, 3)]
    for a in axes[1:]:
        a.sharex(axes[0])
    plot_trajectories(axes, frames)
    fig.suptitle(plain(title), fontsize=10)
    fig.subplots_adjust(left=0.06, right=0.98, top=0.94, bottom=0.05, hspace=0.25, wspace=0.05)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    notes = sorted({n for d in drawn for n in d.notes})
    return buf.getvalue(), SheetInfo([d.background for d in drawn], notes)


def thumbnail(img: np.ndarray, max_width: int = 320) -> np.ndarray:
    """`img` scaled down to at most `max_width` pixels wide (nearest: the bone colours stay exact)."""
    import cv2

    h, w = img.shape[:2]
    if w <= max_width:
        return img
    return cv2.resize(img, (max_width, max(1, round(h * max_width / w))), interpolation=cv2.INTER_NEAREST)
