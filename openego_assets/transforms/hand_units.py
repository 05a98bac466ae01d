"""A cheap guard that a reader's camera-frame hands are in meters (not mm or cm)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from openego_assets.errors import ReaderError
from schemas.joints import BONES

# Every MANO-21 bone of an adult hand is 1.5-10 cm long; the median bone is ~3-4 cm.
# mm data gives a median of ~35, cm data ~3.5: far outside this range.
MEDIAN_BONE_RANGE_M = (0.01, 0.12)


def median_bone_length_m(joints: np.ndarray, visible: np.ndarray) -> float:
    """Median length of all bones whose two ends are visible; NaN when none is."""
    seen = np.flatnonzero(visible.any(axis=1))
    if len(seen) > 16:  # a sample of frames is enough to tell meters from millimeters
        seen = seen[:: len(seen) // 16 + 1]
    joints, visible = joints[seen], visible[seen]
    parents = np.array([p for p, _ in BONES])
    children = np.array([c for _, c in BONES])
    both = visible[:, parents] & visible[:, children]
    if not both.any():
        return float("nan")
    lengths = np.linalg.norm(joints[:, children] - joints[:, parents], axis=-1)
    return float(np.median(lengths[both]))


def check_meters(joints: np.ndarray, visible: np.ndarray, file: str | Path, hand: str) -> None:
    """Raise ReaderError when the visible bones are not hand-sized in meters."""
    med = median_bone_length_m(joints, visible)
    lo, hi = MEDIAN_BONE_RANGE_M
    if np.isfinite(med) and not lo <= med <= hi:
        raise ReaderError(
            file,
            f"{hand} hand bones have a median length of {med:.4g} m (expected {lo}-{hi} m): "
            "the positions are not in meters (mm?) or the joints are not a hand",
        )
