"""Figures: per-sequence plots and pose overlays (the paper's Figure 3: ground truth in green, the
estimate in pink), PNG files. Plots use matplotlib's Agg backend (no display needed)."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any, Sequence

import cv2
import numpy as np

from spacepose.atomic import atomic_write_bytes
from spacepose.data.records import Camera, DataError
from spacepose.geometry import project_camera_points, transform_points

GT_COLOUR = (0, 200, 0)  # RGB green


PRED_COLOUR = (255, 60, 170)  # RGB pink


OVERLAY_SIDE = 512  # px, longer side of an overlay image


def save_figure(fig: Any, path: Path) -> None:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=120, bbox_inches="tight")
    atomic_write_bytes(path, buffer.getvalue())


def plot_per_sequence_pck(names: Sequence[str], pck: Sequence[float], path: Path, title: str = "") -> None:
    """The paper's Figure 4: one dot per sequence (its PCK@10, percent), the mean as a red line."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    values = np.asarray(pck, dtype=np.float64)
    x = np.arange(len(values))
    fig, ax = plt.subplots(figsize=(max(4.0, 0.18 * len(values) + 2.0), 3.2))
    try:
        ax.scatter(x, values, s=28, facecolors="none", edgecolors="tab:blue", linewidths=1.4, label="sequence")
        finite = values[np.isfinite(values)]
        if finite.size:
            mean = float(finite.mean())
            ax.axhline(mean, color="tab:red", linewidth=1.5, label=f"mean of sequences {mean:.2f}")
        ax.set_ylim(-2, 102)
        ax.set_ylabel("PCK@10 (%)")
        ax.set_xlabel("sequence")
        if len(names) <= 40:
            ax.set_xticks(x)
            ax.set_xticklabels(names, rotation=90, fontsize=7)
        ax.grid(axis="y", alpha=0.3)
        ax.legend(loc="lower right", fontsize=8)
        if title:
            ax.set_title(title, fontsize=10)
        save_figure(fig, path)
    finally:
        plt.close(fig)


def box_wireframe(keypoints_3d: np.ndarray) -> tuple[np.ndarray, list[tuple[int, int]]]:
    """The axis-aligned body-frame box of the 3D keypoints: (8, 3) corners and its 12 edges."""
    lo, hi = keypoints_3d.min(axis=0), keypoints_3d.max(axis=0)
    corners = np.array([[(lo, hi)[i][0], (lo, hi)[j][1], (lo, hi)[k][2]] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    edges = [(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1]
    return corners, edges


def _polyline_points(start: np.ndarray, end: np.ndarray, samples: int = 16) -> np.ndarray:
    """Points along a 3D segment, so that lens distortion bends the drawn edge as it should."""
    s = np.linspace(0.0, 1.0, samples)[:, None]
    return start[None] * (1 - s) + end[None] * s


def pose_drawing(
    q: np.ndarray, t: np.ndarray, keypoints_3d: np.ndarray, camera: Camera
) -> dict[str, Any] | None:
    """Image-px polylines of a pose: the keypoint box edges and the body axes; None if not drawable.

    Returns {"edges": [(S, 2) px], "axes": [(2, 2) px] for x, y, z, "keypoints": (N, 2) px}. A pose
    with any drawn point at or behind the camera is not drawable.
    """
    if q is None or t is None or not (np.all(np.isfinite(q)) and np.all(np.isfinite(t))):
        return None
    corners, edges = box_wireframe(keypoints_3d)
    extent = float(np.max(keypoints_3d.max(axis=0) - keypoints_3d.min(axis=0)))
    axes_3d = np.vstack([np.zeros(3), 0.6 * extent * np.eye(3)])
    paths = [_polyline_points(corners[a], corners[b]) for a, b in edges]
    all_points = np.vstack(paths + [axes_3d, keypoints_3d])
    cam = transform_points(q, t, all_points)
    if np.any(cam[:, 2] <= 1e-6):
        return None
    uv = project_camera_points(cam, camera.K, camera.dist)
    n_edge = sum(len(p) for p in paths)
    edge_uv = np.split(uv[:n_edge], np.cumsum([len(p) for p in paths])[:-1])
    axes_uv = uv[n_edge : n_edge + 4]
    return {
        "edges": edge_uv,
        "axes": [axes_uv[[0, i]] for i in (1, 2, 3)],
        "keypoints": uv[n_edge + 4 :],
    }


def _view_window(points: np.ndarray, width: int, height: int, margin: float = 0.35) -> tuple[float, float, float]:
    """A square window (x0, y0, side) around finite ``points`` (px), enlarged by ``margin``."""
    finite = points[np.all(np.isfinite(points), axis=1)]
    if finite.size == 0:
        return 0.0, 0.0, float(max(width, height))
    lo, hi = finite.min(axis=0), finite.max(axis=0)
    lo, hi = np.maximum(lo, [0, 0]), np.minimum(hi, [width - 1, height - 1])
    centre = (lo + hi) / 2.0
    side = max(float(np.max(hi - lo)) * (1 + 2 * margin), 32.0)
    return float(centre[0] - side / 2), float(centre[1] - side / 2), side


def _to_int(points: np.ndarray, x0: float, y0: float, scale: float) -> np.ndarray:
    # cv2 draws at integer pixels; shift=3 keeps 1/8 px precision for smooth anti-aliased lines.
    return np.round((points - [x0, y0]) * scale * 8.0).astype(np.int32)


def _draw_poses(canvas: np.ndarray, gt: dict | None, pred: dict | None, view: tuple[float, float, float]) -> None:
    """The poses' keypoint boxes and body axes on the zoomed canvas, in place. Ground truth drawn
    wider underneath, so it still shows where the estimate coincides with it."""
    x0, y0, scale = view
    for drawing, colour, width in ((gt, GT_COLOUR, 4), (pred, PRED_COLOUR, 2)):
        if drawing is None:
            continue
        for path in drawing["edges"]:
            cv2.polylines(canvas, [_to_int(path, x0, y0, scale)], False, colour, width, cv2.LINE_AA, shift=3)
        for name, axis in zip("xyz", drawing["axes"]):
            pts = _to_int(axis, x0, y0, scale)
            cv2.arrowedLine(canvas, tuple(pts[0]), tuple(pts[1]), colour, width, cv2.LINE_AA, shift=3, tipLength=0.12)
            tip = (pts[1] / 8.0).astype(int)
            cv2.putText(canvas, name, (int(tip[0]) + 4, int(tip[1]) - 4), cv2.FONT_HERSHEY_SIMPLEX, 0.5, colour, 1, cv2.LINE_AA)


def _draw_keypoints(canvas: np.ndarray, view: tuple[float, float, float], pred_keypoints: np.ndarray,
                    gt_keypoints: np.ndarray | None, gt_visibility: np.ndarray | None, inliers: np.ndarray | None) -> None:
    """Ground-truth keypoints as green dots (rings where occluded), predicted ones as pink crosses
    (PnP outliers tilted), in place."""
    x0, y0, scale = view
    if gt_keypoints is not None:
        for i, point in enumerate(np.asarray(gt_keypoints, dtype=np.float64).reshape(-1, 2)):
            if np.all(np.isfinite(point)):
                centre = tuple(int(v) for v in _to_int(point[None], x0, y0, scale)[0])
                occluded = gt_visibility is not None and not bool(gt_visibility[i])
                cv2.circle(canvas, centre, 5 * 8, GT_COLOUR, 2 if occluded else -1, cv2.LINE_AA, shift=3)
    for i, point in enumerate(np.asarray(pred_keypoints, dtype=np.float64).reshape(-1, 2)):
        if not np.all(np.isfinite(point)):
            continue
        centre = ((point - [x0, y0]) * scale).round().astype(int)
        outlier = inliers is not None and not bool(inliers[i])
        marker = cv2.MARKER_TILTED_CROSS if outlier else cv2.MARKER_CROSS
        cv2.drawMarker(canvas, (int(centre[0]), int(centre[1])), PRED_COLOUR, marker, 14, 2, cv2.LINE_AA)


def draw_overlay(
    image: np.ndarray,
    camera: Camera,
    keypoints_3d: np.ndarray,
    pred_keypoints: np.ndarray,
    q_pred: np.ndarray | None,
    t_pred: np.ndarray | None,
    q_gt: np.ndarray | None = None,
    t_gt: np.ndarray | None = None,
    gt_keypoints: np.ndarray | None = None,
    inliers: np.ndarray | None = None,
    caption: str = "",
    gt_visibility: np.ndarray | None = None,
) -> np.ndarray:
    """The paper's Figure 3 for one frame: (H, W, 3) uint8 RGB image -> zoomed RGB overlay.

    Draws the ground-truth pose (green) and the estimate (pink) as the projected box of the 3D
    keypoints and the body axes (labelled x, y, z), the ground-truth keypoints as green dots (rings
    where ``gt_visibility`` marks them occluded) and the predicted ones as pink crosses (PnP outliers
    as tilted crosses), zoomed on the spacecraft; the caption is written at the top. Poses that are
    missing or behind the camera are left out.
    """
    gt = pose_drawing(q_gt, t_gt, keypoints_3d, camera) if q_gt is not None else None
    pred = pose_drawing(q_pred, t_pred, keypoints_3d, camera) if q_pred is not None else None
    focus = [np.asarray(pred_keypoints, dtype=np.float64).reshape(-1, 2)]
    if gt_keypoints is not None:
        focus.append(np.asarray(gt_keypoints, dtype=np.float64).reshape(-1, 2))
    for drawing in (gt, pred):
        if drawing is not None:
            focus.append(np.vstack(drawing["edges"]))
    height, width = image.shape[:2]
    x0, y0, side = _view_window(np.vstack(focus), width, height)
    scale = OVERLAY_SIDE / side
    warp = np.array([[scale, 0, -x0 * scale], [0, scale, -y0 * scale]])
    canvas = cv2.warpAffine(image, warp, (OVERLAY_SIDE, OVERLAY_SIDE), flags=cv2.INTER_LINEAR)
    canvas = np.ascontiguousarray(canvas)

    view = (x0, y0, scale)
    _draw_poses(canvas, gt, pred, view)
    _draw_keypoints(canvas, view, pred_keypoints, gt_keypoints, gt_visibility, inliers)
    if caption:
        cv2.rectangle(canvas, (0, 0), (OVERLAY_SIDE, 22), (0, 0, 0), -1)
        cv2.putText(canvas, caption, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    return canvas


def write_png(path: Path, rgb: np.ndarray) -> None:
    """Atomic PNG of an (H, W, 3) uint8 RGB image."""
    ok, encoded = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    if not ok:
        raise ValueError(f"could not encode {path} as PNG")
    atomic_write_bytes(path, encoded.tobytes())


def read_rgb(path: Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB of an image file; DataError naming the file when it cannot be read."""
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise DataError(f"cannot read image {path} (missing, corrupt or not an image)")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)

