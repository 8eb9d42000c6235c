"""Per-frame labels from a pose and the rendered ground truth: keypoints, visibility, bounding box.

- Keypoints: the exact projection of the body-frame keypoints with the pose and K
  (``geometry.project_points``), float64, whether or not they fall inside the image.
- Visibility: inside the image and not self-occluded. A keypoint lies on a corner or tip of the
  mesh, so the rendered depth near its pixel is either its own surface (about its depth), a surface
  behind it, background, or an occluder in front. It is visible when, in the 3 x 3 pixels around
  its nearest pixel, some pixel is background or has depth >= z - tolerance; occluded when every
  one of those pixels is a surface more than ``tolerance`` in front of it. Looking at the 3 x 3
  neighbourhood (not just one pixel) keeps corners on a silhouette, where the centre pixel can
  fall just outside the model or on a steeply receding face, from being called occluded.
- Bounding box: the extent of the rendered mask in pixel edges, (min column - 0.5, min row - 0.5,
  max column + 0.5, max row + 0.5), so every mask pixel lies inside; without a mask pixel (the
  model out of view) the box of the projected keypoints.

``mesh_visibility`` gives the same visibility without a rendering, for a pose that is only
estimated (self-training's pseudo-labels): a keypoint is occluded when the sight line through each
pixel of that 3 x 3, as far as the keypoint's depth, meets a triangle more than the same
``depth_tolerance`` in front of it.
"""

from __future__ import annotations

import numpy as np

from spacepose import geometry


def depth_tolerance(z: np.ndarray, length_scale: float = 1.0) -> np.ndarray:
    """Occlusion tolerance (m) at depth z (m): 1 cm plus 0.2 % of the range.

    ``length_scale``: the target's size against the built-in model's (``GeneratorOptions.scene_scale``);
    the 1 cm is a length on the target, so it scales with it (the range term already does).
    """
    return 0.01 * length_scale + 0.002 * np.asarray(z, dtype=np.float64)


def keypoint_visibility(uv: np.ndarray, z: np.ndarray, depth: np.ndarray, length_scale: float = 1.0) -> np.ndarray:
    """(N, 2) pixels, (N,) camera depths (m), (H, W) rendered depth (0 = background) -> (N,) bool;
    ``length_scale`` as in ``depth_tolerance``."""
    height, width = depth.shape
    visible = np.zeros(len(uv), dtype=bool)
    for k, ((u, v), zk) in enumerate(zip(uv, z)):
        if not (zk > 0 and -0.5 <= u < width - 0.5 and -0.5 <= v < height - 0.5):
            continue
        col, row = int(np.floor(u + 0.5)), int(np.floor(v + 0.5))
        window = depth[max(row - 1, 0) : row + 2, max(col - 1, 0) : col + 2]
        not_in_front = (window <= 0) | (window >= zk - depth_tolerance(zk, length_scale))
        visible[k] = bool(not_in_front.any())
    return visible


def mesh_visibility(q: np.ndarray, t: np.ndarray, keypoints_3d: np.ndarray, triangles: np.ndarray, K: np.ndarray,
                    dist: np.ndarray | None, size: tuple[int, int], length_scale: float = 1.0) -> np.ndarray:
    """(N,) bool, ``keypoint_visibility``'s rule without a rendering: keypoints (N, 3) body metres
    posed by q (4,) xyzw and t (3,) m, in an image of ``size`` (W, H) px (K (3, 3), distortion
    ``dist``), against the mesh ``triangles`` (T, 3, 3) body metres. A keypoint inside the image
    and in front of the camera is visible when the sight line through some pixel of the 3 x 3 around
    its nearest one reaches its depth with no triangle more than ``depth_tolerance`` (at
    ``length_scale``) in front of it (``geometry.sight_lines_blocked``); only the triangles whose
    image covers that window are cast against, so a frame costs one pass over the triangles (76
    ms at 330,000 on one core, benchmarks/results/adapt.md)."""
    width, height = size
    cam = geometry.transform_points(q, t, keypoints_3d)
    uv = geometry.project_camera_points(cam, K, dist)
    z = cam[:, 2]
    inside = (z > 0) & geometry.inside_image(uv, width, height)
    visible = np.zeros(len(keypoints_3d), dtype=bool)
    if not inside.any():
        return visible
    # One matrix product and element-wise extremes: a CAD mesh has hundreds of thousands of triangles.
    rotation = geometry.quat_to_matrix(q)
    posed = (np.asarray(triangles, np.float64).reshape(-1, 3) @ rotation.T + t).reshape(-1, 3, 3)
    corners = geometry.project_camera_points(np.where(posed[..., 2:] > 0, posed, 1.0), K, dist)
    left, right = (np.minimum(np.minimum(corners[:, 0, 0], corners[:, 1, 0]), corners[:, 2, 0]),
                   np.maximum(np.maximum(corners[:, 0, 0], corners[:, 1, 0]), corners[:, 2, 0]))
    top, bottom = (np.minimum(np.minimum(corners[:, 0, 1], corners[:, 1, 1]), corners[:, 2, 1]),
                   np.maximum(np.maximum(corners[:, 0, 1], corners[:, 1, 1]), corners[:, 2, 1]))
    behind = (posed[:, 0, 2] <= 0) | (posed[:, 1, 2] <= 0) | (posed[:, 2, 2] <= 0)  # always a candidate
    for k in np.flatnonzero(inside):
        pixels = _window_pixels(uv[k], width, height)
        (x0, y0), (x1, y1) = pixels.min(axis=0) - 0.5, pixels.max(axis=0) + 0.5
        near = behind | ((left <= x1) & (right >= x0) & (top <= y1) & (bottom >= y0))
        ideal = geometry.undistort_pixels(pixels, K, dist)
        rays = np.linalg.solve(np.asarray(K, np.float64), np.c_[ideal, np.ones(len(ideal))].T).T
        ends = rays / rays[:, 2:] * z[k]  # each pixel's sight line, as far as the keypoint's depth
        reach = 1.0 - depth_tolerance(z[k], length_scale) / z[k]
        visible[k] = not geometry.sight_lines_blocked(ends, posed[near], np.full(len(ends), reach)).all()
    return visible


def _window_pixels(uv: np.ndarray, width: int, height: int) -> np.ndarray:
    """(P, 2) the centres of the pixels of the 3 x 3 around the one nearest ``uv`` (2,), clipped to
    the image (``keypoint_visibility``'s window)."""
    col, row = int(np.floor(uv[0] + 0.5)), int(np.floor(uv[1] + 0.5))
    cols = np.arange(max(col - 1, 0), min(col + 2, width))
    rows = np.arange(max(row - 1, 0), min(row + 2, height))
    return np.array([(c, r) for r in rows for c in cols], dtype=np.float64)


def mask_bbox(mask: np.ndarray) -> np.ndarray | None:
    """(H, W) bool -> (4,) float64 (xmin, ymin, xmax, ymax) in pixel edges, or None if empty."""
    cols = np.flatnonzero(mask.any(axis=0))
    if cols.size == 0:
        return None
    rows = np.flatnonzero(mask.any(axis=1))
    return np.array([cols[0] - 0.5, rows[0] - 0.5, cols[-1] + 0.5, rows[-1] + 0.5])


def frame_labels(
    q: np.ndarray, t: np.ndarray, keypoints_3d: np.ndarray, K: np.ndarray, depth: np.ndarray, part_id: np.ndarray,
    length_scale: float = 1.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Keypoints (N, 2) px, visibility (N,) bool and bbox (4,) of one rendered frame (``length_scale``
    as in ``depth_tolerance``)."""
    cam = geometry.transform_points(q, t, keypoints_3d)
    uv = geometry.project_camera_points(cam, K)
    visibility = keypoint_visibility(uv, cam[:, 2], depth, length_scale)
    box = mask_bbox(part_id > 0)
    if box is None:
        box = geometry.bounding_box(uv)
    return uv, visibility, box
