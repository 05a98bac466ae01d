"""A cheap guard that a reader's camera-frame hands are in meters (not mm or cm)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from openego_assets.errors import ReaderError
from schemas.joints import BONES

# Every MANO-21 bone of an adult hand is 1.5-10 cm long; the median bone is ~3-4 cm.
# mm data gives a median of ~35, cm data ~3.5: far outside this range.
MEDIAN_BONE_RANGE_M = (0.01, 0.12)
_PARENTS = np.array([p for p, _ in BONES])
_CHILDREN = np.array([c for _, c in BONES])


def median_bone_length_m(joints: np.ndarray, visible: np.ndarray) -> float:
    """Median length of all bones whose two ends are visible; NaN when none is."""
    seen = np.flatnonzero(visible.any(axis=1))
    if len(seen) > 16:  # a sample of frames is enough to tell meters from millimeters
        seen = seen[:: len(seen) // 16 + 1]
    joints, visible = joints[seen], visible[seen]
    both = visible[:, _PARENTS] & visible[:, _CHILDREN]
    d = (joints[:, _CHILDREN] - joints[:, _PARENTS])[both]
    if not len(d):
        return float("nan")
    sq = np.einsum("ij,ij->i", d, d)  # squared lengths: the median commutes with sqrt
    k = len(sq) // 2
    part = np.partition(sq, [k - 1, k] if len(sq) % 2 == 0 else [k])
    mid = part[k] if len(sq) % 2 else np.sqrt(part[k - 1]) / 2 + np.sqrt(part[k]) / 2
    return float(np.sqrt(mid) if len(sq) % 2 else mid)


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
