"""Rigid transforms, quaternions and projections, vectorized over frames."""

from __future__ import annotations

import numpy as np


def finite_xyz(points: np.ndarray) -> np.ndarray:
    """(..., 3) points -> (...) bool, True where all three coordinates are finite.

    Three (...) views instead of `np.isfinite(points).all(-1)`: numpy's reduction over a trailing
    axis of 3 is ~10x slower (measured 15 vs 200 us on 264 x 42 points).
    """
    if points.shape[-1] != 3:
        raise ValueError(f"expected (..., 3) points, got shape {points.shape}")
    return np.isfinite(points[..., 0]) & np.isfinite(points[..., 1]) & np.isfinite(points[..., 2])


def quat_wxyz_to_matrix(q: np.ndarray) -> np.ndarray:
    """(..., 4) unit quaternions w, x, y, z -> (..., 3, 3) rotation matrices."""
    q = np.asarray(q, np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def quat_xyzw_to_matrix(q: np.ndarray) -> np.ndarray:
    """(..., 4) quaternions x, y, z, w -> (..., 3, 3)."""
    q = np.asarray(q, np.float64)
    return quat_wxyz_to_matrix(np.concatenate([q[..., 3:4], q[..., :3]], axis=-1))


def matrix_to_quat_wxyz(r: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices -> (..., 4) quaternions w, x, y, z with w >= 0."""
    r = np.asarray(r, np.float64)
    m = r.reshape(-1, 3, 3)
    out = np.empty((m.shape[0], 4))
    for i, a in enumerate(m):
        tr = np.trace(a)
        if tr > 0:
            s = np.sqrt(tr + 1.0) * 2
            out[i] = [0.25 * s, (a[2, 1] - a[1, 2]) / s, (a[0, 2] - a[2, 0]) / s, (a[1, 0] - a[0, 1]) / s]
        elif a[0, 0] > a[1, 1] and a[0, 0] > a[2, 2]:
            s = np.sqrt(1.0 + a[0, 0] - a[1, 1] - a[2, 2]) * 2
            out[i] = [(a[2, 1] - a[1, 2]) / s, 0.25 * s, (a[0, 1] + a[1, 0]) / s, (a[0, 2] + a[2, 0]) / s]
        elif a[1, 1] > a[2, 2]:
            s = np.sqrt(1.0 + a[1, 1] - a[0, 0] - a[2, 2]) * 2
            out[i] = [(a[0, 2] - a[2, 0]) / s, (a[0, 1] + a[1, 0]) / s, 0.25 * s, (a[1, 2] + a[2, 1]) / s]
        else:
            s = np.sqrt(1.0 + a[2, 2] - a[0, 0] - a[1, 1]) * 2
            out[i] = [(a[1, 0] - a[0, 1]) / s, (a[0, 2] + a[2, 0]) / s, (a[1, 2] + a[2, 1]) / s, 0.25 * s]
    out *= np.where(out[:, :1] < 0, -1.0, 1.0)
    return out.reshape(r.shape[:-2] + (4,))


def rigid(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """(..., 3, 3), (..., 3) -> (..., 4, 4) homogeneous transforms."""
    rotation = np.asarray(rotation, np.float64)
    out = np.zeros(rotation.shape[:-2] + (4, 4))
    out[..., :3, :3] = rotation
    out[..., :3, 3] = translation
    out[..., 3, 3] = 1.0
    return out


def invert_rigid(m: np.ndarray) -> np.ndarray:
    """Inverse of (..., 4, 4) rigid transforms without a general matrix inverse."""
    m = np.asarray(m, np.float64)
    r = np.swapaxes(m[..., :3, :3], -1, -2)
    return rigid(r, -np.einsum("...ij,...j->...i", r, m[..., :3, 3]))


def apply_rigid(m: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply (T, 4, 4) (or (4, 4)) transforms to (T, J, 3) (or (J, 3)) points."""
    m = np.asarray(m, np.float64)
    p = np.asarray(points, np.float64)
    return np.einsum("...ij,...kj->...ki", m[..., :3, :3], p) + m[..., None, :3, 3]


def world_to_camera(points_world: np.ndarray, camera_to_world: np.ndarray) -> np.ndarray:
    """(T, J, 3) world points -> camera frame, given per-frame camera-to-world poses (T, 4, 4)."""
    return apply_rigid(invert_rigid(camera_to_world), points_world)


def project_pinhole(points: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(..., 3) camera-frame points (OpenCV) -> (..., 2) pixels; NaN where z <= 0."""
    p = np.asarray(points, np.float64)
    z = p[..., 2:3]
    uv = p[..., :2] / np.where(z > 0, z, np.nan)
    return uv * np.array([K[0][0], K[1][1]]) + np.array([K[0][2], K[1][2]])


def back_project(uv: np.ndarray, depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """X = z * K^-1 [u, v, 1]: (..., 2) pixels with (...) depths in meters -> (..., 3)."""
    uv = np.asarray(uv, np.float64)
    z = np.asarray(depth, np.float64)
    x = (uv[..., 0] - K[0][2]) / K[0][0] * z
    y = (uv[..., 1] - K[1][2]) / K[1][1] * z
    return np.stack([x, y, z], axis=-1)
