"""UmeTrack hand model forward kinematics (the profile that ships with HOT3D), numpy, vectorized.

Follows the HOT3D / hand_tracking_toolkit skinning code: 20 joints (thumb, index, middle, ring,
pinky, 4 each) rotate about `joint_rotation_axes` through `joint_rest_positions`; each finger's
local transforms chain from the wrist transform and give 3 frames. Skinning frames: 0 root (=
wrist), 1 wrist, 2-4 thumb, 5-7 index, 8-10 middle, 11-13 ring, 14-16 pinky. A landmark is the
weighted sum of its bones' frames applied to its rest position. The model is a LEFT hand; the
right hand is the same model with the x column of the wrist transform negated. Rest positions are
in millimetres; this module works in metres.

UmeTrack's 21 landmarks: 0-4 tips (thumb, index, middle, ring, pinky), 5 wrist, 6 thumb
intermediate, 7 thumb distal, 8-10 index proximal/intermediate/distal, 11-13 middle, 14-16 ring,
17-19 pinky, 20 palm centre. There is no thumb CMC landmark; the thumb's metacarpal bone rotates
about the pivot of thumb joint 1, which `thumb_base_pivot` returns.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

NUM_JOINTS = 20  # articulated joints used (the profile lists 22; the last two are wrist joints, unused)
NUM_FRAMES = 17
DOF_PER_FINGER = 4
MM_TO_M = 1e-3

# UmeTrack landmark index of each canonical MANO-21 joint; -1 = not a landmark (thumb CMC).
LANDMARK_FOR_JOINT: tuple[int, ...] = (
    5,
    -1, 6, 7, 0,
    8, 9, 10, 1,
    11, 12, 13, 2,
    14, 15, 16, 3,
    17, 18, 19, 4,
)  # fmt: skip
THUMB_CMC_JOINT = 1  # index into MANO-21 of the thumb CMC
THUMB_BASE_JOINT = 1  # UmeTrack joint whose pivot carries the thumb metacarpal

REQUIRED_KEYS = (
    "joint_rotation_axes",
    "joint_rest_positions",
    "landmark_rest_positions",
    "landmark_rest_bone_indices",
    "landmark_rest_bone_weights",
)


@dataclass(frozen=True)
class UmeTrackProfile:
    joint_rotation_axes: np.ndarray  # (>=20, 3) unit axes in the rest (wrist) frame
    joint_rest_positions: np.ndarray  # (>=20, 3) metres
    landmark_rest_positions: np.ndarray  # (21, 3) metres
    landmark_bone_indices: np.ndarray  # (21, K) int, skinning frame per weight
    landmark_bone_weights: np.ndarray  # (21, K)

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> UmeTrackProfile:
        """From `umetrack_hand_user_profile.json` content ({"hand_model": {...}} or the inner dict)."""
        m = data.get("hand_model", data)
        missing = [k for k in REQUIRED_KEYS if k not in m]
        if missing:
            raise ValueError(f"UmeTrack profile lacks {missing}")
        axes = np.asarray(m["joint_rotation_axes"], np.float64)
        rest = np.asarray(m["joint_rest_positions"], np.float64) * MM_TO_M
        lm = np.asarray(m["landmark_rest_positions"], np.float64) * MM_TO_M
        idx = np.asarray(m["landmark_rest_bone_indices"]).astype(np.int64)
        w = np.asarray(m["landmark_rest_bone_weights"], np.float64)
        if axes.ndim != 2 or axes.shape[0] < NUM_JOINTS or axes.shape[1] != 3 or rest.shape != axes.shape:
            raise ValueError(
                f"joint axes/rest positions have shapes {axes.shape}/{rest.shape}, expected (22, 3)"
            )
        if lm.shape != (21, 3) or idx.shape != w.shape or idx.shape[0] != 21:
            raise ValueError(
                f"landmarks have shapes {lm.shape}, {idx.shape}, {w.shape}, expected (21, 3), (21, K)"
            )
        if idx.min() < 0 or idx.max() >= NUM_FRAMES:
            raise ValueError(f"landmark bone indices outside 0..{NUM_FRAMES - 1}")
        if not (np.isfinite(axes).all() and np.isfinite(rest).all() and np.isfinite(lm).all()):
            raise ValueError("profile has non-finite values")
        return cls(axes, rest, lm, idx, w)


def _axis_angle_matrices(axis_angle: np.ndarray) -> np.ndarray:
    """(..., 3) rotation vectors -> (..., 3, 3) (Rodrigues)."""
    theta = np.linalg.norm(axis_angle, axis=-1, keepdims=True)
    k = axis_angle / np.where(theta > 1e-12, theta, 1.0)
    kx, ky, kz = np.moveaxis(k, -1, 0)
    zero = np.zeros_like(kx)
    K = np.stack(
        [np.stack([zero, -kz, ky], -1), np.stack([kz, zero, -kx], -1), np.stack([-ky, kx, zero], -1)], -2
    )
    s = np.sin(theta)[..., None]
    c = np.cos(theta)[..., None]
    return np.eye(3) + s * K + (1 - c) * (K @ K)


def skinning_frames(profile: UmeTrackProfile, joint_angles: np.ndarray, wrist: np.ndarray) -> np.ndarray:
    """(T, 17, 4, 4) skinning frames from (T, >=20) joint angles and (T, 4, 4) wrist transforms."""
    angles = np.asarray(joint_angles, np.float64)[:, :NUM_JOINTS]
    t = angles.shape[0]
    axes = profile.joint_rotation_axes[:NUM_JOINTS]
    rest = profile.joint_rest_positions[:NUM_JOINTS]
    rot = _axis_angle_matrices(axes[None] * angles[..., None])  # (T, 20, 3, 3)
    local = np.zeros((t, NUM_JOINTS, 4, 4))
    local[..., :3, :3] = rot
    # Rotation about the rest pivot: x -> R (x - c) + c.
    local[..., :3, 3] = rest[None] - np.einsum("tjab,jb->tja", rot, rest)
    local[..., 3, 3] = 1.0
    frames = np.empty((t, NUM_FRAMES, 4, 4))
    frames[:, 0] = wrist
    frames[:, 1] = wrist
    for f in range(5):
        m = wrist
        chain = []
        for j in range(DOF_PER_FINGER):
            m = m @ local[:, DOF_PER_FINGER * f + j]
            chain.append(m)
        frames[:, 2 + 3 * f : 5 + 3 * f] = np.stack(chain[1:], axis=1)
    return frames


def mirrored_wrist(wrist: np.ndarray, is_right: bool) -> np.ndarray:
    """The left-hand model drives a right hand through the wrist transform with its x column negated."""
    w = np.array(wrist, np.float64, copy=True)
    if is_right:
        w[..., :, 0] *= -1.0
    return w


def landmarks(
    profile: UmeTrackProfile, joint_angles: np.ndarray, wrist: np.ndarray, is_right: bool
) -> np.ndarray:
    """(T, 21, 3) UmeTrack landmarks in the wrist transform's parent frame (e.g. world), metres."""
    frames = skinning_frames(profile, joint_angles, mirrored_wrist(wrist, is_right))
    sel = frames[:, profile.landmark_bone_indices]  # (T, 21, K, 4, 4)
    pts = np.einsum("tlkab,lb->tlka", sel[..., :3, :3], profile.landmark_rest_positions) + sel[..., :3, 3]
    return np.einsum("tlka,lk->tla", pts, profile.landmark_bone_weights)


def thumb_base_pivot(
    profile: UmeTrackProfile, joint_angles: np.ndarray, wrist: np.ndarray, is_right: bool
) -> np.ndarray:
    """(T, 3) posed pivot of thumb joint 1 (the proximal end of the thumb metacarpal bone)."""
    frames = skinning_frames(profile, joint_angles, mirrored_wrist(wrist, is_right))
    # Thumb frame 2 = wrist @ L0 @ L1; L1 keeps its own pivot fixed, so frame 2 moves it as L0 does.
    c = profile.joint_rest_positions[THUMB_BASE_JOINT]
    return np.einsum("tab,b->ta", frames[:, 2, :3, :3], c) + frames[:, 2, :3, 3]


def mano21(
    profile: UmeTrackProfile,
    joint_angles: np.ndarray,
    wrist: np.ndarray,
    is_right: bool,
    thumb_cmc: str = "model",
) -> np.ndarray:
    """(T, 21, 3) canonical MANO-21 joints; the thumb CMC from the model ("model") or NaN ("invisible")."""
    lm = landmarks(profile, joint_angles, wrist, is_right)
    idx = np.array(LANDMARK_FOR_JOINT)
    out = lm[:, np.where(idx < 0, 0, idx)]
    if thumb_cmc == "model":
        out[:, THUMB_CMC_JOINT] = thumb_base_pivot(profile, joint_angles, wrist, is_right)
    elif thumb_cmc == "invisible":
        out[:, THUMB_CMC_JOINT] = np.nan
    else:
        raise ValueError(f"thumb_cmc must be 'model' or 'invisible', got {thumb_cmc!r}")
    return out
