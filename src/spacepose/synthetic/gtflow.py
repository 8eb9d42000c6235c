"""Ground-truth optical flow from rendered depth and two poses (the spacecraft is rigid).

For a pixel (u, v) of frame t on the spacecraft (depth z > 0)::

    p_cam_t  = z * K^-1 (u, v, 1)                 back-project
    p_body   = R_t^T (p_cam_t - t_t)              into the body frame
    p_cam_n  = R_n p_body + t_n                   into the neighbour's camera frame
    (u', v') = project(K, p_cam_n)                flow = (u' - u, v' - v)

The flow is valid where frame t shows the spacecraft and the point is seen in the neighbour: its
nearest pixel there is inside the image, shows the same part, and has a depth within a tolerance
of z'_n (otherwise something else, nearer, covers it). Background pixels have flow 0, invalid:
the background is fixed within a sequence, so its true flow is 0, but it carries no signal.
"""

from __future__ import annotations

import numpy as np

from spacepose import geometry


def occlusion_tolerance(z: np.ndarray, length_scale: float = 1.0) -> np.ndarray:
    """Depth tolerance (m) of the occlusion test at depth z (m): 2 cm plus 0.5 % of the range; the
    2 cm is a length on the target and scales with ``length_scale`` (its size against the built-in
    model's, ``GeneratorOptions.scene_scale``)."""
    return 0.02 * length_scale + 0.005 * z


def rigid_flow(
    depth: np.ndarray,
    part_id: np.ndarray,
    pose_t: tuple[np.ndarray, np.ndarray],
    pose_n: tuple[np.ndarray, np.ndarray],
    K: np.ndarray,
    depth_n: np.ndarray,
    part_id_n: np.ndarray,
    length_scale: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Flow from frame t to a neighbour n.

    depth, depth_n: (H, W) float32 camera z in metres (0 = background) of t and n; part_id,
    part_id_n: (H, W) uint8; pose_t, pose_n: (q (4,) xyzw, t (3,) m); K: (3, 3); length_scale: as in
    ``occlusion_tolerance``.
    Returns flow (H, W, 2) float32 pixels (channel 0 = u) and valid (H, W) bool.
    """
    height, width = depth.shape
    flow = np.zeros((height, width, 2), dtype=np.float32)
    valid = np.zeros((height, width), dtype=bool)
    pixels = np.flatnonzero(depth > 0)  # flat indices: one gather/scatter instead of two
    if pixels.size == 0:
        return flow, valid
    z = depth.ravel()[pixels].astype(np.float64)
    v, u = np.divmod(pixels, width)
    u, v = u.astype(np.float64), v.astype(np.float64)
    # p_cam_n = R_n R_t^T (p_cam_t - t_t) + t_n = M (z K^-1 (u, v, 1)) + offset, written per
    # component: NumPy temporaries of N values instead of (N, 3) matrices (5x faster).
    R_rel = geometry.quat_to_matrix(pose_n[0]) @ geometry.quat_to_matrix(pose_t[0]).T
    offset = np.asarray(pose_n[1], dtype=np.float64) - R_rel @ np.asarray(pose_t[1], dtype=np.float64)
    M = R_rel @ np.linalg.inv(K)
    x = z * (M[0, 0] * u + M[0, 1] * v + M[0, 2]) + offset[0]
    y = z * (M[1, 0] * u + M[1, 1] * v + M[1, 2]) + offset[1]
    zn = z * (M[2, 0] * u + M[2, 1] * v + M[2, 2]) + offset[2]
    un = (K[0, 0] * x + K[0, 1] * y) / zn + K[0, 2]
    vn = K[1, 1] * y / zn + K[1, 2]
    flat_flow = flow.reshape(-1, 2)
    flat_flow[pixels, 0] = un - u
    flat_flow[pixels, 1] = vn - v
    col_n = np.floor(un + 0.5)
    row_n = np.floor(vn + 0.5)
    inside = (zn > 0) & (col_n >= 0) & (col_n < width) & (row_n >= 0) & (row_n < height)
    index = np.where(inside, row_n * width + col_n, 0).astype(np.intp)
    seen_depth = depth_n.ravel()[index].astype(np.float64)
    seen = (
        inside
        & (part_id_n.ravel()[index] == part_id.ravel()[pixels])
        & (np.abs(seen_depth - zn) <= occlusion_tolerance(zn, length_scale))
    )
    valid.ravel()[pixels] = seen
    return flow, valid
