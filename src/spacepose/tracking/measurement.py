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
from spacepose.geometry import project_camera_points, rotvec_to_quat, transform_points

STEP_RAD = 1e-6
STEP_M = 1e-6


def _perturbations() -> np.ndarray:
    """(12, 4, 3) affine maps of camera points: +- a small left rotation about each axis, then +- a
    small shift along each axis (rows: the 3 x 3 linear part, then the shift)."""
    from spacepose.geometry import quat_to_matrix

    maps = []
    for axis in range(6):
        for sign in (1.0, -1.0):
            linear, shift = np.eye(3), np.zeros(3)
            if axis < 3:
                rotvec = np.zeros(3)
                rotvec[axis] = sign * STEP_RAD
                linear = quat_to_matrix(rotvec_to_quat(rotvec))
            else:
                shift[axis - 3] = sign * STEP_M
            maps.append(np.vstack([linear, shift]))
    return np.stack(maps)


PERTURBATIONS = _perturbations()


def projection_jacobian(q: np.ndarray, t: np.ndarray, points: np.ndarray, camera: Camera) -> np.ndarray:
    """(2M, 6) d u / d (dtheta, dt) of M body points at pose (q, t), central differences, all twelve
    perturbed projections in one vectorised call."""
    cam = transform_points(q, t, points)  # (M, 3)
    centred = cam - t
    # A left rotation E turns camera points about the camera origin's translate: E (p - t) + t.
    moved = np.einsum("kij,mj->kmi", PERTURBATIONS[:, :3], centred)
    moved = moved + t + PERTURBATIONS[:, None, 3]
    projected = project_camera_points(moved, camera.K, camera.dist)  # (12, M, 2)
    steps = np.array([STEP_RAD] * 3 + [STEP_M] * 3)
    columns = (projected[0::2] - projected[1::2]) / (2 * steps[:, None, None])  # (6, M, 2)
    return columns.reshape(6, -1).T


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
