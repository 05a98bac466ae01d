"""Metric-vs-horizon plot (PNG) of every model in an evaluation."""

from __future__ import annotations

import base64
from pathlib import Path

import matplotlib
import numpy as np

from openego_assets.atomic import atomic_path

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def plot_metrics(rows: list[dict], path: str | Path, title: str = "") -> Path:
    """rows: evaluation_metrics rows; plots the overall rows (source null) of each model."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    overall = [r for r in rows if r.get("source") is None]
    models = sorted({r["model_id"] for r in overall})
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.6))
    for ax, metric in zip(axes, ("aed", "fed", "dtw"), strict=True):
        for m in models:
            pts = sorted((r["horizon"], r[metric]) for r in overall if r["model_id"] == m)
            ax.plot([p[0] for p in pts], [p[1] for p in pts], marker="o", label=m)
        ax.set_xlabel("horizon (frames at 15 fps)")
        ax.set_ylabel(f"{metric.upper()} (m)")
        ax.set_xscale("log", base=2)
        hs = sorted({r["horizon"] for r in overall})
        ax.set_xticks(hs, [str(h) for h in hs])
        ax.minorticks_off()
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=90)
    plt.close(fig)
    return path


_TRACKED = {"wrist": 0, "thumb tip": 4, "index tip": 8, "little tip": 20}  # MANO-21 indices


def plot_trajectories(
    pred: np.ndarray,
    target: np.ndarray,
    mask: np.ndarray,
    labels: list[str],
    path: str | Path,
    title: str = "",
) -> Path:
    """Predicted (dashed) vs true (solid) wrist and fingertip paths of a few windows, one panel per
    window, in the image plane (camera x right, y down; meters). pred/target (N, T, 42, 3), mask
    (N, T, 42); per window the hand that truly moves more is drawn, invisible true steps are gaps."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    n = max(1, len(pred))
    fig, axes = plt.subplots(1, n, figsize=(3.4 * n, 3.4), squeeze=False)
    for k, ax in enumerate(axes[0]):
        if k >= len(pred):
            ax.axis("off")
            continue
        travel = [
            np.nansum(
                np.where(
                    mask[k, 1:, h * 21], np.linalg.norm(np.diff(target[k, :, h * 21], axis=0), axis=-1), 0
                )
            )
            for h in (0, 1)
        ]
        hand = int(np.argmax(travel))
        for c, (name, j) in enumerate(_TRACKED.items()):
            jj = hand * 21 + j
            true = np.where(mask[k, :, jj, None], target[k, :, jj], np.nan)
            colour = f"C{c}"
            ax.plot(true[:, 0], true[:, 1], "-", color=colour, label=name)
            ax.plot(pred[k, :, jj, 0], pred[k, :, jj, 1], "--", color=colour)
            ax.plot(pred[k, :1, jj, 0], pred[k, :1, jj, 1], "o", color=colour, ms=3)
        ax.set_title(f"{labels[k]}\n{'left' if hand == 0 else 'right'} hand", fontsize=7)
        ax.invert_yaxis()  # camera y points down
        ax.set_aspect("equal", adjustable="datalim")
        ax.tick_params(labelsize=6)
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=6)
    if title:
        fig.suptitle(title, fontsize=8)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=90, format="png")
    plt.close(fig)
    return path


def png_markdown(path: str | Path, alt: str = "metrics vs horizon") -> str:
    """The PNG inlined as a Markdown image (for Dagster metadata)."""
    data = base64.b64encode(Path(path).read_bytes()).decode()
    return f"![{alt}](data:image/png;base64,{data})"
