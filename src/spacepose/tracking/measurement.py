"""A PnP pose as a filter measurement: its covariance from the keypoints that gave it.

For the inlier keypoints' projections u(q, t) (image px), the Jacobian J (2M x 6) with respect to a
left attitude perturbation dtheta (camera axes) and a position perturbation dt gives, for
independent keypoint errors of sigma px, the Gauss-Newton covariance sigma^2 (J^T J)^-1. sigma is
max(``min_sigma_px``, the PnP reprojection error of the inliers): the network's own keypoint noise
as PnP saw it, floored.
"""

from __future__ import annotations

import numpy as np

from spacepose.data.records import Camera
from spacepose.geometry import project_points, quat_multiply, rotvec_to_quat

STEP_RAD = 1e-6
STEP_M = 1e-6


def projection_jacobian(q: np.ndarray, t: np.ndarray, points: np.ndarray, camera: Camera) -> np.ndarray:
    """(2M, 6) d u / d (dtheta, dt) of M body points at pose (q, t), central differences."""
    columns = []
    for axis in range(6):
        step = np.zeros(6)
        step[axis] = STEP_RAD if axis < 3 else STEP_M
        projected = []
        for sign in (1.0, -1.0):
            q_step = quat_multiply(rotvec_to_quat(sign * step[:3]), q)
            projected.append(project_points(q_step, t + sign * step[3:], points, camera.K, camera.dist))
        columns.append(((projected[0] - projected[1]) / (2 * step[axis])).reshape(-1))
    return np.stack(columns, axis=1)


def measurement_covariance(q: np.ndarray, t: np.ndarray, keypoints_3d: np.ndarray, inliers: np.ndarray,
                           camera: Camera, reprojection_px: float, min_sigma_px: float) -> np.ndarray:
    """(6, 6) covariance of a PnP pose over (dtheta rad, dt m), from its inlier keypoints."""
    points = np.asarray(keypoints_3d, dtype=np.float64)[np.asarray(inliers, dtype=bool)]
    if len(points) < 3:
        points = np.asarray(keypoints_3d, dtype=np.float64)
    jacobian = projection_jacobian(np.asarray(q, float), np.asarray(t, float), points, camera)
    sigma = max(float(min_sigma_px), float(reprojection_px) if np.isfinite(reprojection_px) else 0.0)
    information = jacobian.T @ jacobian
    # A tiny ridge keeps near-degenerate geometry (few, nearly collinear points) invertible.
    information += np.eye(6) * 1e-9 * np.trace(information)
    covariance = sigma**2 * np.linalg.inv(information)
    return 0.5 * (covariance + covariance.T)
