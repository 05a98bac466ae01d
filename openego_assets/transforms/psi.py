"""Microsoft \\psi (HoloLens 2 capture) axis conventions vs OpenCV.

\\psi uses x forward, y left, z up for the world and for every sensor's local frame. OpenCV
cameras use x right, y down, z forward. Both official HoloAssist codebases convert with
A = [[0,0,1],[-1,0,0],[0,-1,0]] (OpenCV -> \\psi), i.e. x_cv = -y_psi, y_cv = -z_psi, z_cv = x_psi.
"""

from __future__ import annotations

import numpy as np

# OpenCV coordinates -> \psi coordinates (a rotation, so its inverse is its transpose).
OPENCV_TO_PSI = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
PSI_TO_OPENCV = OPENCV_TO_PSI.T


def psi_camera_from_world_opencv(camera_to_world_psi: np.ndarray) -> np.ndarray:
    """(N,4,4) \\psi camera-to-world poses -> (N,4,4) transforms world -> OpenCV camera frame.

    p_cv = PSI_TO_OPENCV @ inv(T_cam2world) @ p_world; non-finite poses give NaN rows.
    """
    m = np.asarray(camera_to_world_psi, np.float64)
    rt = np.swapaxes(m[..., :3, :3], -1, -2)
    out = np.zeros(m.shape)
    out[..., :3, :3] = PSI_TO_OPENCV @ rt
    out[..., :3, 3] = -np.einsum("ij,...jk,...k->...i", PSI_TO_OPENCV, rt, m[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def psi_pose_from_opencv_camera_to_world(camera_to_world_cv: np.ndarray) -> np.ndarray:
    """Inverse of the reader's convention: an OpenCV camera-to-world pose as \\psi stores it."""
    m = np.array(camera_to_world_cv, np.float64)
    m[..., :3, :3] = m[..., :3, :3] @ PSI_TO_OPENCV
    return m
