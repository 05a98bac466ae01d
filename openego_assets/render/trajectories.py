"""Wrist and fingertip trajectories of a clip: x, y, z (camera frame, m) over time, per hand."""

from __future__ import annotations

import io

import numpy as np

from openego_assets.render.overlay import LEFT_BGR, RIGHT_BGR, Frame
from schemas.joints import JOINT_INDEX

TRACKED = ("wrist", "thumb_tip", "index_tip", "middle_tip", "ring_tip", "little_tip")
_STYLE = dict(zip(TRACKED, ("-", "--", "-.", ":", (0, (5, 1)), (0, (1, 2))), strict=True))


def plain(text: str) -> str:
    """Text for a matplotlib title as written: a `$` in a label would start mathtext (and an odd
    number of them fail to parse)."""
    return text.replace("$", r"\$")


def _rgb(bgr: tuple[int, int, int]) -> tuple[float, float, float]:
    return bgr[2] / 255, bgr[1] / 255, bgr[0] / 255


def plot_trajectories(axes, frames: list[Frame], *, t_mark: float | None = None) -> None:
    """Draw on three matplotlib axes (x, y, z). NaN (no value or not visible) leaves a gap."""
    t = np.array([f.t_s for f in frames])
    for hand, bgr in (("left", LEFT_BGR), ("right", RIGHT_BGR)):
        color = _rgb(bgr) if hand == "right" else (0.0, 0.6, 0.0)  # pure green is unreadable on white
        if not frames:
            continue
        joints = np.stack([f.joints[hand] for f in frames])  # (T, 21, 3)
        visible = np.stack([f.visible[hand] for f in frames])  # (T, 21)
        for name in TRACKED:
            j = JOINT_INDEX[name]
            xyz = np.where(visible[:, j, None], joints[:, j], np.nan)
            for axis, ax in enumerate(axes):
                ax.plot(t, xyz[:, axis], color=color, linestyle=_STYLE[name], linewidth=1.0,
                        label=f"{hand} {name}" if axis == 0 else None)  # fmt: skip
    for axis, ax in enumerate(axes):
        ax.set_ylabel(f"{'xyz'[axis]} (m)")
        ax.grid(alpha=0.3)
        if t_mark is not None:
            ax.axvline(t_mark, color="0.4", linewidth=0.8)
    axes[-1].set_xlabel("t (s)")
    if frames:
        axes[0].legend(fontsize=6, ncol=4, loc="upper right")


def trajectories_png(frames: list[Frame], title: str, *, width_px: int = 900, height_px: int = 600) -> bytes:
    """A PNG of `plot_trajectories` (matplotlib's Agg backend; no display)."""
    from matplotlib.figure import Figure

    dpi = 100
    fig = Figure(figsize=(width_px / dpi, height_px / dpi), dpi=dpi)
    axes = fig.subplots(3, 1, sharex=True)
    plot_trajectories(list(axes), frames)
    fig.suptitle(plain(title), fontsize=9)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return buf.getvalue()
