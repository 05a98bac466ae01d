"""Project Aria / Quest FisheyeRadTanThinPrism ("FISHEYE624") camera model in numpy.

Formula of projectaria_tools `FisheyeRadTanThinPrism.h`: with a = x/z, b = y/z, r = |(a, b)|,
th = atan(r), the radial term is (th + k0 th^3 + ... + k5 th^13) (a, b) / r; tangential
[(2 xr^2 + rd^2) p0 + 2 xr yr p1, (2 yr^2 + rd^2) p1 + 2 xr yr p0]; thin prism
[s0 rd^2 + s1 rd^4, s2 rd^2 + s3 rd^4]; then u = fx * ud + cx, v = fy * vd + cy.

Parameter vectors: 15 values (Aria: f, cx, cy, k0..k5, p0, p1, s0..s3) or 16 (fx, fy, cx, cy, ...).
Pixel coordinates refer to the raw (unrotated) sensor image.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np

MODEL_NAME = "FisheyeRadTanThinPrism"


def camera_model_dict(
    params: list[float] | np.ndarray, width: int, height: int, label: str = ""
) -> dict[str, Any]:
    """The JSON-able description stored in `Recording.camera_model` (always 16 named values)."""
    p = [float(v) for v in np.asarray(params, np.float64).reshape(-1)]
    if len(p) == 15:
        fx = fy = p[0]
        rest = p[1:]
    elif len(p) == 16:
        fx, fy = p[0], p[1]
        rest = p[2:]
    else:
        raise ValueError(f"{MODEL_NAME} needs 15 or 16 parameters, got {len(p)}")
    cx, cy = rest[0], rest[1]
    return {
        "model": MODEL_NAME,
        "label": label,
        "width": int(width),
        "height": int(height),
        "fx": fx,
        "fy": fy,
        "cx": cx,
        "cy": cy,
        "k": rest[2:8],  # radial k0..k5
        "p": rest[8:10],  # tangential p0, p1
        "s": rest[10:14],  # thin prism s0..s3
        "image_orientation": "raw sensor (unrotated)",
    }


def _as_dict(camera_model: dict[str, Any] | str) -> dict[str, Any]:
    return json.loads(camera_model) if isinstance(camera_model, str) else camera_model


def pinhole_intrinsics(camera_model: dict[str, Any] | str) -> np.ndarray:
    """The linear part (3, 3) only: good near the image centre, not for projecting fisheye images."""
    m = _as_dict(camera_model)
    return np.array([[m["fx"], 0.0, m["cx"]], [0.0, m["fy"], m["cy"]], [0.0, 0.0, 1.0]])


def project_points(points_cam: np.ndarray, camera_model: dict[str, Any] | str) -> np.ndarray:
    """(..., 3) camera-frame points (OpenCV axes) -> (..., 2) pixels; NaN where z <= 0 or not finite."""
    m = _as_dict(camera_model)
    if m.get("model") != MODEL_NAME:
        raise ValueError(f"camera model {m.get('model')!r} is not {MODEL_NAME}")
    p = np.asarray(points_cam, np.float64)
    z = p[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        ab = p[..., :2] / np.where(z > 0, z, np.nan)[..., None]
    r = np.linalg.norm(ab, axis=-1)
    th = np.arctan(r)
    th2 = th * th
    k = np.asarray(m["k"], np.float64)
    radial = np.ones_like(th)
    power = th2.copy()
    for ki in k:
        radial = radial + ki * power
        power = power * th2
    th_div_r = np.where(r < np.finfo(np.float64).eps, 1.0, th / np.where(r > 0, r, 1.0))
    xr = (radial * th_div_r)[..., None] * ab
    rd2 = np.sum(xr * xr, axis=-1)
    pt = np.asarray(m["p"], np.float64)
    s = np.asarray(m["s"], np.float64)
    dot = 2.0 * (xr[..., 0] * pt[0] + xr[..., 1] * pt[1])
    ud = xr[..., 0] + dot * xr[..., 0] + rd2 * pt[0] + s[0] * rd2 + s[1] * rd2 * rd2
    vd = xr[..., 1] + dot * xr[..., 1] + rd2 * pt[1] + s[2] * rd2 + s[3] * rd2 * rd2
    return np.stack([m["fx"] * ud + m["cx"], m["fy"] * vd + m["cy"]], axis=-1)


def in_image(points_cam: np.ndarray, camera_model: dict[str, Any] | str, min_z: float = 0.0) -> np.ndarray:
    """(...) bool: the point is in front of the camera and projects inside the image."""
    m = _as_dict(camera_model)
    uv = project_points(points_cam, m)
    z = np.asarray(points_cam, np.float64)[..., 2]
    with np.errstate(invalid="ignore"):
        return (
            (z > min_z)
            & np.isfinite(uv).all(axis=-1)
            & (uv[..., 0] >= 0)
            & (uv[..., 0] < m["width"])
            & (uv[..., 1] >= 0)
            & (uv[..., 1] < m["height"])
        )
