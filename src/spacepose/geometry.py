"""Pose geometry: quaternions, rotations, projection. One convention everywhere.

- Pose: ``p_cam = R(q) @ p_body + t`` (OpenCV camera: x right, y down, z forward; metres).
- Quaternions are scalar-last ``(x, y, z, w)`` as in SPADES, SPARK and scipy.
- Pixels: OpenCV's convention, the centre of the pixel in column i, row j is at ``(u, v) = (i, j)``.

All functions are vectorised over any leading batch dimensions (``...``) and use float64.
"""

from __future__ import annotations

import math

import cv2
import numpy as np


def _as_float(x: np.ndarray) -> np.ndarray:
    return np.asarray(x, dtype=np.float64)


def quat_normalize(q: np.ndarray) -> np.ndarray:
    """(..., 4) -> unit quaternions. Raises ValueError on a zero or non-finite quaternion."""
    q = _as_float(q)
    if q.shape == (4,):  # one quaternion: the same sum of squares, in the same order, on floats
        x, y, z, w = q.tolist()
        n = math.sqrt(x * x + y * y + z * z + w * w)
        if not math.isfinite(n) or n < 1e-12:
            raise ValueError("quaternion with zero or non-finite norm cannot be normalised")
        return np.array([x / n, y / n, z / n, w / n])
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if not np.all(np.isfinite(norm)) or np.any(norm < 1e-12):
        raise ValueError("quaternion with zero or non-finite norm cannot be normalised")
    return q / norm


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(..., 4) xyzw quaternions (normalised here) -> (..., 3, 3) rotation matrices."""
    q = quat_normalize(q)
    if q.ndim == 1:  # one quaternion (the tracker's many small calls): the same arithmetic on floats
        x, y, z, w = q.tolist()
        xx, yy, zz, xy, xz, yz, wx, wy, wz = x * x, y * y, z * z, x * y, x * z, y * z, w * x, w * y, w * z
        return np.array([[1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy)],
                         [2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx)],
                         [2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy)]])
    x, y, z, w = np.moveaxis(q, -1, 0)
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    rows = [
        [1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy)],
        [2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx)],
        [2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy)],
    ]
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices -> (..., 4) unit xyzw quaternions with w >= 0.

    Shepperd's method: picks the numerically largest of w, x, y, z for each matrix.
    """
    R = _as_float(R)
    batch = R.shape[:-2]
    m = R.reshape(-1, 3, 3)
    q = np.empty((m.shape[0], 4))
    trace = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
    diag = np.stack([m[:, 0, 0], m[:, 1, 1], m[:, 2, 2], trace], axis=1)
    choice = np.argmax(diag, axis=1)
    for i in range(m.shape[0]):
        r = m[i]
        c = choice[i]
        if c == 3:
            s = 2.0 * np.sqrt(max(1.0 + trace[i], 1e-300))
            q[i] = [(r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, 0.25 * s]
        elif c == 0:
            s = 2.0 * np.sqrt(max(1.0 + r[0, 0] - r[1, 1] - r[2, 2], 1e-300))
            q[i] = [0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s, (r[2, 1] - r[1, 2]) / s]
        elif c == 1:
            s = 2.0 * np.sqrt(max(1.0 + r[1, 1] - r[0, 0] - r[2, 2], 1e-300))
            q[i] = [(r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s, (r[0, 2] - r[2, 0]) / s]
        else:
            s = 2.0 * np.sqrt(max(1.0 + r[2, 2] - r[0, 0] - r[1, 1], 1e-300))
            q[i] = [(r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s, (r[1, 0] - r[0, 1]) / s]
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 3] < 0] *= -1.0
    return q.reshape(batch + (4,))


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a ⊗ b of xyzw quaternions: R(a ⊗ b) = R(a) @ R(b)."""
    a, b = _as_float(a), _as_float(b)
    if a.ndim == 1 and b.ndim == 1:  # one product: the same arithmetic on floats, without array overhead
        ax, ay, az, aw = a.tolist()
        bx, by, bz, bw = b.tolist()
        return np.array([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                         aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz])
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=-1,
    )


def quat_conjugate(q: np.ndarray) -> np.ndarray:
    """Conjugate; the inverse of a unit quaternion."""
    q = _as_float(q)
    return np.concatenate([-q[..., :3], q[..., 3:]], axis=-1)


def quat_inverse(q: np.ndarray) -> np.ndarray:
    """Inverse of any non-zero quaternion."""
    q = _as_float(q)
    return quat_conjugate(q) / np.sum(q * q, axis=-1, keepdims=True)


def quat_from_axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """(..., 3) axes (normalised here) and (...) angles in radians -> (..., 4) xyzw quaternions."""
    axis = _as_float(axis)
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    half = 0.5 * _as_float(angle)[..., None]
    return np.concatenate([axis * np.sin(half), np.cos(half)], axis=-1)


def quat_to_rotvec(q: np.ndarray) -> np.ndarray:
    """(..., 4) xyzw -> (..., 3) rotation vectors (axis * angle, radians), as cv2.Rodrigues takes."""
    q = quat_normalize(q)
    if q.shape == (4,):  # one quaternion: the same formulas on floats
        x, y, z, w = (-q if q[3] < 0 else q).tolist()
        sin_half = math.sqrt(x * x + y * y + z * z)
        scale = 2.0 * math.atan2(sin_half, w) / sin_half if sin_half > 1e-12 else 2.0
        return np.array([x * scale, y * scale, z * scale])
    q = np.where(q[..., 3:] < 0, -q, q)
    vec = q[..., :3]
    sin_half = np.linalg.norm(vec, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(sin_half, q[..., 3:])
    safe = np.where(sin_half > 1e-12, sin_half, 1.0)
    # Near identity angle / sin(angle/2) -> 2.
    scale = np.where(sin_half > 1e-12, angle / safe, 2.0)
    return vec * scale


def rotvec_to_quat(rotvec: np.ndarray) -> np.ndarray:
    """(..., 3) rotation vectors (radians) -> (..., 4) xyzw quaternions."""
    rotvec = _as_float(rotvec)
    if rotvec.shape == (3,):  # one rotation: the same formulas on floats
        x, y, z = rotvec.tolist()
        angle = math.sqrt(x * x + y * y + z * z)
        scale = math.sin(0.5 * angle) / angle if angle > 1e-12 else 0.5
        return np.array([x * scale, y * scale, z * scale, math.cos(0.5 * angle)])
    angle = np.linalg.norm(rotvec, axis=-1, keepdims=True)
    half = 0.5 * angle
    safe = np.where(angle > 1e-12, angle, 1.0)
    scale = np.where(angle > 1e-12, np.sin(half) / safe, 0.5)
    return np.concatenate([rotvec * scale, np.cos(half)], axis=-1)


def transform_points(q: np.ndarray, t: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Body points to the camera frame: (..., 4), (..., 3), (N, 3) or (..., N, 3) -> (..., N, 3)."""
    R = quat_to_matrix(q)
    points = _as_float(points)
    return np.einsum("...ij,...nj->...ni", R, points) + _as_float(t)[..., None, :]


def project_points(
    q: np.ndarray,
    t: np.ndarray,
    points: np.ndarray,
    K: np.ndarray,
    dist: np.ndarray | None = None,
) -> np.ndarray:
    """Project body-frame points to pixels with OpenCV's camera model (distortion included).

    q: (..., 4) xyzw, t: (..., 3) metres, points: (N, 3) body frame, K: (3, 3),
    dist: OpenCV coefficients (k1, k2, p1, p2[, k3[, k4, k5, k6[, s1..s4[, tx, ty]]]]) or None.
    Returns (..., N, 2) pixel coordinates (u, v). Points behind the camera give meaningless pixels;
    check depths with ``transform_points`` where that matters.
    """
    cam = transform_points(q, t, points)
    return project_camera_points(cam, K, dist)


def project_camera_points(cam: np.ndarray, K: np.ndarray, dist: np.ndarray | None = None) -> np.ndarray:
    """(..., N, 3) camera-frame points -> (..., N, 2) pixels, OpenCV model with distortion."""
    cam = _as_float(cam)
    K = _as_float(K)
    z = cam[..., 2]
    x = cam[..., 0] / z
    y = cam[..., 1] / z
    d = np.zeros(14)
    if dist is not None:
        dist = _as_float(dist).ravel()
        d[: dist.size] = dist
    if np.any(d != 0):
        k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4 = d[:12]
        if np.any(d[12:] != 0):
            raise ValueError("tilted-sensor distortion (tauX, tauY) is not supported")
        r2 = x * x + y * y
        r4 = r2 * r2
        r6 = r4 * r2
        radial = (1 + k1 * r2 + k2 * r4 + k3 * r6) / (1 + k4 * r2 + k5 * r4 + k6 * r6)
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x) + s1 * r2 + s2 * r4
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y + s3 * r2 + s4 * r4
        x, y = xd, yd
    u = K[0, 0] * x + K[0, 1] * y + K[0, 2]
    v = K[1, 1] * y + K[1, 2]
    return np.stack([u, v], axis=-1)


def undistort_pixels(uv: np.ndarray, K: np.ndarray, dist: np.ndarray | None) -> np.ndarray:
    """(N, 2) distorted pixels -> (N, 2) ideal pinhole pixels with the same K (OpenCV's iteration)."""
    uv = _as_float(uv).reshape(-1, 1, 2)
    if dist is None or not np.any(_as_float(dist)):
        return uv.reshape(-1, 2)
    out = cv2.undistortPoints(uv, _as_float(K), _as_float(dist), P=_as_float(K))
    return out.reshape(-1, 2)


def inside_image(uv: np.ndarray, width: int, height: int) -> np.ndarray:
    """(..., 2) pixels -> (...) bool: inside the image's pixel edges, [-0.5, W - 0.5) x [-0.5, H - 0.5)
    (NaN pixels are outside)."""
    uv = _as_float(uv)
    with np.errstate(invalid="ignore"):
        return ((uv[..., 0] >= -0.5) & (uv[..., 0] < width - 0.5)
                & (uv[..., 1] >= -0.5) & (uv[..., 1] < height - 0.5))


def bounding_box(uv: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """(..., N, 2) pixels -> (..., 4) box (xmin, ymin, xmax, ymax); ``mask`` (..., N) selects points.

    Frames with no selected point get NaN boxes.
    """
    uv = _as_float(uv)
    if mask is None:
        return np.concatenate([uv.min(axis=-2), uv.max(axis=-2)], axis=-1)
    mask = np.asarray(mask, dtype=bool)[..., None]
    lo = np.where(mask, uv, np.inf).min(axis=-2)
    hi = np.where(mask, uv, -np.inf).max(axis=-2)
    box = np.concatenate([lo, hi], axis=-1)
    return np.where(np.isfinite(box), box, np.nan)


def box_diagonal(box: np.ndarray) -> np.ndarray:
    """(..., 4) boxes -> (...) diagonal length in pixels."""
    box = _as_float(box)
    return np.hypot(box[..., 2] - box[..., 0], box[..., 3] - box[..., 1])


def sight_lines_blocked(points: np.ndarray, triangles: np.ndarray, reach: np.ndarray,
                        chunk: int = 65536) -> np.ndarray:
    """Which of ``points`` (N, 3) camera metres a triangle hides from the camera centre.

    The sight line of point k is the segment s * points[k], 0 < s < reach[k] ((N,) fractions of the
    way, e.g. 1 - tolerance / depth so that the triangles a surface point lies on do not hide it).
    ``triangles`` (T, 3, 3) camera metres, either side facing; a line through a triangle's edge or
    corner counts as blocked (Moller-Trumbore). Returns (N,) bool. The triangles are taken
    ``chunk`` at a time, so a dense mesh costs O(N x chunk) memory.
    """
    points = _as_float(points).reshape(-1, 3)
    reach = np.broadcast_to(_as_float(reach), (len(points),))
    triangles = _as_float(triangles).reshape(-1, 3, 3)
    blocked = np.zeros(len(points), dtype=bool)
    for first in range(0, len(triangles), chunk):
        part = triangles[first:first + chunk]
        a, e1, e2 = part[:, 0], part[:, 1] - part[:, 0], part[:, 2] - part[:, 0]
        p = np.cross(points[:, None, :], e2[None])                        # (N, T, 3)
        det = np.einsum("tk,ntk->nt", e1, p)
        usable = np.abs(det) > 1e-12                                       # not parallel to the line
        inv = np.where(usable, 1.0 / np.where(usable, det, 1.0), 0.0)
        to_origin = -a                                                     # the line starts at the camera
        u = np.einsum("tk,ntk->nt", to_origin, p) * inv
        q = np.cross(to_origin, e1)                                        # (T, 3)
        v = np.einsum("nk,tk->nt", points, q) * inv
        s = np.einsum("tk,tk->t", e2, q)[None] * inv
        hit = usable & (u >= 0) & (v >= 0) & (u + v <= 1) & (s > 1e-9) & (s < reach[:, None])
        blocked |= hit.any(axis=1)
    return blocked
