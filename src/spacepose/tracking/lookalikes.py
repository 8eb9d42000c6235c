"""Look-alike attitudes: body rotations that map the keypoint set nearly onto itself.

A spacecraft whose keypoints are nearly symmetric (Proba-2's box and its solar wings under a half
turn) has poses that put a *relabelled* keypoint set where the true pose puts the true one: the
network can answer either, and PnP then gives a pose half a turn off. ``find_lookalikes`` finds
those rotations from points.json alone.

A look-alike is a rotation R_s with a relabelling pi such that R_s (X_i - c) + c ~ X_pi(i) for
every keypoint i (c the keypoints' centroid, body frame). Then a pose (R, t) and its look-alike
``lookalike_pose``, (R R_s, t + R (c - R_s c)), put keypoint i of one where the other puts
keypoint pi(i): the two answer the same image if the labels are swapped.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from spacepose.geometry import (
    matrix_to_quat,
    quat_multiply,
    quat_to_matrix,
    rotvec_to_quat,
)


@dataclass(frozen=True)
class Lookalike:
    """A body rotation ``rotation`` (3, 3) and the relabelling ``permutation`` (N,) with
    R (X_i - c) + c ~ X_permutation[i]; ``residual_m`` the RMS of that match, metres, and
    ``angle_deg`` the rotation's angle."""

    rotation: np.ndarray
    permutation: np.ndarray
    residual_m: float
    angle_deg: float
    quaternion: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "quaternion", matrix_to_quat(self.rotation))  # xyzw, computed once


def _kabsch(source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """The rotation R minimising sum |R s_k - t_k|^2 over matched rows (K, 3) of centred points."""
    u, _, vt = np.linalg.svd(target.T @ source)
    d = np.sign(np.linalg.det(u @ vt))
    return u @ np.diag([1.0, 1.0, d]) @ vt


def _candidate_rotations(points: np.ndarray, length_tolerance: float) -> list[np.ndarray]:
    """Rotations taking an ordered pair of keypoints (a, b) onto another pair (c, d) of the same
    lengths and angle (each point's distance to the centroid, and their angle): every symmetry of
    the set maps some non-collinear pair onto another, so the search is complete."""
    norms = np.linalg.norm(points, axis=1)
    n = len(points)
    pairs = [(a, b) for a in range(n) for b in range(n)
             if a != b and np.linalg.norm(np.cross(points[a], points[b])) > 1e-6 * (norms[a] * norms[b] + 1e-12)]
    rotations = []
    for a, b in pairs[: 4 * n]:  # a few base pairs suffice: each is mapped onto every matching pair
        for c, d in pairs:
            if abs(norms[a] - norms[c]) > length_tolerance or abs(norms[b] - norms[d]) > length_tolerance:
                continue
            if abs(np.dot(points[a], points[b]) - np.dot(points[c], points[d])) > length_tolerance * (norms[a] + norms[b]):
                continue
            source = np.stack([points[a], points[b], np.cross(points[a], points[b])])
            target = np.stack([points[c], points[d], np.cross(points[c], points[d])])
            rotations.append(_kabsch(source, target))
    return rotations


def find_lookalikes(keypoints_3d: np.ndarray, tolerance: float = 0.05, min_angle_deg: float = 10.0) -> list[Lookalike]:
    """The look-alike rotations of a keypoint set (N, 3), metres, best match first.

    ``tolerance``: the largest RMS residual kept, as a fraction of the set's RMS radius about its
    centroid (0.05: 5 %). Rotations under ``min_angle_deg`` are the identity and left out; near-equal
    rotations (within 2 deg) are kept once. A generic set gives none.
    """
    points = np.asarray(keypoints_3d, dtype=np.float64)
    centred = points - points.mean(axis=0)
    radius = float(np.sqrt((centred**2).sum(axis=1).mean()))
    if len(points) < 3 or radius <= 0:
        return []
    found: list[Lookalike] = []
    for rotation in _candidate_rotations(centred, tolerance * radius * 2):
        moved = centred @ rotation.T
        cost = np.linalg.norm(moved[:, None, :] - centred[None, :, :], axis=2)
        rows, permutation = linear_sum_assignment(cost)
        residual = float(np.sqrt((cost[rows, permutation] ** 2).mean()))
        angle = float(np.degrees(np.arccos(np.clip((np.trace(rotation) - 1) / 2, -1, 1))))
        if residual > tolerance * radius or angle < min_angle_deg:
            continue
        if any(_angle_between(rotation, f.rotation) < 2.0 for f in found):
            continue
        found.append(Lookalike(rotation, permutation.astype(np.int64), residual, angle))
    return sorted(found, key=lambda f: f.residual_m)


def _angle_between(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(a.T @ b) - 1) / 2, -1, 1))))


def lookalike_pose(q: np.ndarray, t: np.ndarray, lookalike: Lookalike, keypoints_3d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The pose that puts keypoint i where (q, t) puts keypoint ``permutation[i]``: (R R_s,
    t + R (c - R_s c)), q xyzw, t metres."""
    centroid = np.asarray(keypoints_3d, dtype=np.float64).mean(axis=0)
    rotation = quat_to_matrix(q)
    q_new = quat_multiply(q, lookalike.quaternion)
    t_new = np.asarray(t, dtype=np.float64) + rotation @ (centroid - lookalike.rotation @ centroid)
    return q_new / np.linalg.norm(q_new), t_new


def lookalikes_from_config(rotations_deg: list[list[float]], keypoints_3d: np.ndarray) -> list[Lookalike]:
    """Look-alikes given as body rotation vectors in degrees (``track.lookalikes``), each with the
    relabelling that matches best and its residual."""
    points = np.asarray(keypoints_3d, dtype=np.float64)
    centred = points - points.mean(axis=0)
    result = []
    for rotvec in rotations_deg:
        rotation = quat_to_matrix(rotvec_to_quat(np.radians(np.asarray(rotvec, dtype=np.float64))))
        cost = np.linalg.norm((centred @ rotation.T)[:, None, :] - centred[None, :, :], axis=2)
        rows, permutation = linear_sum_assignment(cost)
        residual = float(np.sqrt((cost[rows, permutation] ** 2).mean()))
        angle = float(np.degrees(np.linalg.norm(np.radians(rotvec))))
        result.append(Lookalike(rotation, permutation.astype(np.int64), residual, angle))
    return result
