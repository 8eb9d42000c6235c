"""Report helpers: atomic file writers, the submission and keypoints CSVs of ``Predictions``, markdown tables, plots and overlays.

Every writer goes through a temporary file in the target's folder and ``os.replace``, so a report
folder never holds a half-written file. Plots use matplotlib's Agg backend (no display needed).
Overlays follow the paper's Figure 3: ground truth in green, the estimate in pink.
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import Any, Iterable, Sequence

import cv2
import numpy as np

from spacepose.atomic import atomic_write_bytes, atomic_write_text  # noqa: F401  (re-exported)
from spacepose.data.records import Camera, DataError
from spacepose.geometry import project_camera_points, transform_points
from spacepose.inference.predictions import Predictions

# The SPARK-2024 stream 2 submission schema, in this order.
PREDICTION_COLUMNS = ("filename", "sequence", "Tx", "Ty", "Tz", "Qx", "Qy", "Qz", "Qw")
GT_COLOUR = (0, 200, 0)  # RGB green
PRED_COLOUR = (255, 60, 170)  # RGB pink
OVERLAY_SIDE = 512  # px, longer side of an overlay image


def _json_ready(value: Any) -> Any:
    """NaN and infinities become null (JSON has neither); numpy scalars become Python numbers."""
    if isinstance(value, dict):
        return {str(k): _json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_ready(v) for v in value]
    if isinstance(value, np.ndarray):
        return _json_ready(value.tolist())
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        value = float(value)
        return value if math.isfinite(value) else None
    if isinstance(value, (np.bool_,)):
        return bool(value)
    if isinstance(value, Path):
        return str(value)
    return value


def write_json(path: Path, data: dict[str, Any]) -> None:
    """Atomic, indented JSON; NaN values are written as null."""
    atomic_write_text(path, json.dumps(_json_ready(data), indent=2, allow_nan=False) + "\n")


def format_cell(value: Any, digits: int = 6) -> str:
    """A CSV cell: floats with ``digits`` significant digits, NaN as "nan", others as str."""
    if isinstance(value, (float, np.floating)):
        return f"{float(value):.{digits}g}"
    return str(value)


def write_csv(path: Path, header: Sequence[str], rows: Iterable[Sequence[Any]], digits: int = 6) -> None:
    """Atomic CSV with a header row."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(header)
    for row in rows:
        writer.writerow([format_cell(v, digits) for v in row])
    atomic_write_text(path, buffer.getvalue())


def write_dict_rows(path: Path, rows: list[dict[str, Any]], digits: int = 6) -> None:
    """Atomic CSV of a list of dicts sharing their keys (the first row's keys are the header)."""
    if not rows:
        write_csv(path, [], [], digits)
        return
    header = list(rows[0])
    write_csv(path, header, ([row[k] for k in header] for row in rows), digits)


# ----------------------------------------------------------------------------------------------
# The submission CSV


def write_predictions_csv(
    path: Path, filenames: Sequence[str], sequences: Sequence[str], q: np.ndarray, t: np.ndarray
) -> None:
    """SPARK submission schema ``filename, sequence, Tx, Ty, Tz, Qx, Qy, Qz, Qw``; t metres, q xyzw.

    Frames without a pose (PnP failed) are written with "nan" values, so the file lists every frame
    and a failure is visible rather than silently replaced.
    """
    q = np.asarray(q, dtype=np.float64).reshape(-1, 4)
    t = np.asarray(t, dtype=np.float64).reshape(-1, 3)
    if not (len(filenames) == len(sequences) == q.shape[0] == t.shape[0]):
        raise ValueError("write_predictions_csv: filenames, sequences, q and t must have one entry per frame")
    rows = ([f, s, *t[i], *q[i]] for i, (f, s) in enumerate(zip(filenames, sequences)))
    write_csv(path, PREDICTION_COLUMNS, rows, digits=10)


def write_predictions(path: Path, predictions: Predictions) -> None:
    """The SPARK submission CSV of ``predictions`` (nan rows where PnP failed)."""
    poses = predictions.poses
    if poses is None:
        q = np.full((len(predictions), 4), np.nan)
        t = np.full((len(predictions), 3), np.nan)
    else:
        q, t = poses.q, poses.t
    write_predictions_csv(path, list(predictions.filename), list(predictions.sequence), q, t)


def write_keypoints_csv(path: Path, predictions: Predictions) -> None:
    """Per frame: filename, sequence, frame, pose_success, reason, reprojection_px, crop box, then
    kp{i}_u, kp{i}_v (image px), kp{i}_conf, kp{i}_inlier for each keypoint."""
    n = predictions.keypoints.shape[1]
    header = ["filename", "sequence", "frame", "pose_success", "reason", "reprojection_px",
              "box_xmin", "box_ymin", "box_xmax", "box_ymax"]
    for i in range(n):
        header += [f"kp{i}_u", f"kp{i}_v", f"kp{i}_conf", f"kp{i}_inlier"]
    poses = predictions.poses
    boxes = predictions.boxes if predictions.boxes is not None else np.full((len(predictions), 4), np.nan)
    rows = []
    for f in range(len(predictions)):
        row: list[Any] = [predictions.filename[f], predictions.sequence[f], int(predictions.frame_number[f])]
        if poses is not None:
            row += [int(poses.success[f]), poses.reasons[f], float(poses.reprojection_px[f])]
        else:
            row += ["", "poses not solved", float("nan")]
        row += [float(v) for v in boxes[f]]
        for i in range(n):
            inlier = int(poses.inliers[f, i]) if poses is not None else ""
            row += [float(predictions.keypoints[f, i, 0]), float(predictions.keypoints[f, i, 1]),
                    float(predictions.confidence[f, i]), inlier]
        rows.append(row)
    write_csv(path, header, rows, digits=9)


def read_predictions_csv(path: Path) -> dict[str, Any]:
    """Read a submission CSV back: {"filename": [...], "sequence": [...], "t": (F, 3), "q": (F, 4)}."""
    path = Path(path)
    try:
        with open(path, newline="") as handle:
            reader = csv.reader(handle)
            header = next(reader, None)
            rows = list(reader)
    except OSError as exc:
        raise DataError(f"cannot read predictions {path}: {exc.strerror}") from None
    if header is None or tuple(header) != PREDICTION_COLUMNS:
        raise DataError(f"{path}: expected the header {','.join(PREDICTION_COLUMNS)}, got {header}")
    values = np.empty((len(rows), 7))
    for i, row in enumerate(rows):
        if len(row) != len(PREDICTION_COLUMNS):
            raise DataError(f"{path}: row {i + 1} has {len(row)} fields, expected {len(PREDICTION_COLUMNS)}")
        try:
            values[i] = [float(v) for v in row[2:]]
        except ValueError:
            raise DataError(f"{path}: row {i + 1}: a pose value is not a number: {row[2:]}") from None
    return {
        "filename": [r[0] for r in rows],
        "sequence": [r[1] for r in rows],
        "t": values[:, :3],
        "q": values[:, 3:],
    }


# ----------------------------------------------------------------------------------------------
# Markdown


def format_number(value: Any, digits: int = 3) -> str:
    """Fixed-point with ``digits`` decimals for floats ("n/a" for NaN or None); others as str."""
    if value is None:
        return "n/a"
    if isinstance(value, (float, np.floating)):
        return "n/a" if not math.isfinite(float(value)) else f"{float(value):.{digits}f}"
    return str(value)


def markdown_table(
    headers: Sequence[str],
    rows: Sequence[Sequence[Any]],
    digits: Sequence[int] | int = 3,
    bold: dict[tuple[int, int], bool] | None = None,
) -> str:
    """A GitHub markdown table. ``digits`` per column (or one for all); ``bold`` marks (row, col)."""
    if isinstance(digits, int):
        digits = [digits] * len(headers)
    lines = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    for r, row in enumerate(rows):
        cells = []
        for c, value in enumerate(row):
            text = format_number(value, digits[c])
            if bold and bold.get((r, c)) and text != "n/a":
                text = f"**{text}**"
            cells.append(text)
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def best_cells(rows: Sequence[Sequence[Any]], columns: dict[int, str]) -> dict[tuple[int, int], bool]:
    """Mark the best finite value per column: ``columns`` maps a column index to "max" or "min"."""
    marks: dict[tuple[int, int], bool] = {}
    for c, rule in columns.items():
        values = [float(r[c]) if r[c] is not None else float("nan") for r in rows]
        finite = [v for v in values if math.isfinite(v)]
        if not finite:
            continue
        best = max(finite) if rule == "max" else min(finite)
        for r, v in enumerate(values):
            if v == best:
                marks[(r, c)] = True
    return marks


# ----------------------------------------------------------------------------------------------
# Plots


def _save_figure(fig: Any, path: Path) -> None:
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
        _save_figure(fig, path)
    finally:
        plt.close(fig)


# ----------------------------------------------------------------------------------------------
# Overlays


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

    # Ground truth drawn wider underneath, so it still shows where the estimate coincides with it.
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

    if gt_keypoints is not None:
        for i, point in enumerate(np.asarray(gt_keypoints, dtype=np.float64).reshape(-1, 2)):
            if np.all(np.isfinite(point)):
                centre = tuple(int(v) for v in _to_int(point[None], x0, y0, scale)[0])
                occluded = gt_visibility is not None and not bool(gt_visibility[i])
                cv2.circle(canvas, centre, 5 * 8, GT_COLOUR, 2 if occluded else -1, cv2.LINE_AA, shift=3)
    pred_keypoints = np.asarray(pred_keypoints, dtype=np.float64).reshape(-1, 2)
    for i, point in enumerate(pred_keypoints):
        if not np.all(np.isfinite(point)):
            continue
        centre = ((point - [x0, y0]) * scale).round().astype(int)
        outlier = inliers is not None and not bool(inliers[i])
        marker = cv2.MARKER_TILTED_CROSS if outlier else cv2.MARKER_CROSS
        cv2.drawMarker(canvas, (int(centre[0]), int(centre[1])), PRED_COLOUR, marker, 14, 2, cv2.LINE_AA)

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


# ----------------------------------------------------------------------------------------------
# The evaluation report


def _main_table(summary: dict[str, Any]) -> str:
    """The paper's Table 1 layout, one row per PCK normalisation."""
    rows = []
    for norm, label in (("pred", "predicted-keypoint box (the paper)"), ("gt", "ground-truth keypoint box")):
        rows.append(
            [
                label,
                summary.get(f"pck10_{norm}"),
                summary.get(f"pck5_{norm}"),
                summary.get(f"pck1_{norm}"),
                summary.get("e_t"),
                summary.get("e_q_deg"),
                summary.get("e_pose"),
            ]
        )
    return markdown_table(
        ["PCK normalisation", "PCK@10 (%)", "PCK@5 (%)", "PCK@1 (%)", "E_t (m)", "E_q (deg)", "E_P"],
        rows,
        digits=[0, 2, 2, 2, 4, 2, 4],
    )


def _pose_table(summary: dict[str, Any], failure_reasons: dict[str, int]) -> str:
    reasons = ", ".join(f"{k}: {v}" for k, v in sorted(failure_reasons.items())) or "none"
    rows = [
        ["E_t mean / median (m)", f"{format_number(summary.get('e_t'), 4)} / {format_number(summary.get('e_t_median'), 4)}"],
        ["E_t / ‖t‖ mean", format_number(summary.get("e_t_rel"), 5)],
        [
            "E_q mean / median (deg)",
            f"{format_number(summary.get('e_q_deg'), 3)} / {format_number(summary.get('e_q_deg_median'), 3)}",
        ],
        ["E_q mean (rad)", format_number(summary.get("e_q_rad"), 5)],
        ["E_P", format_number(summary.get("e_pose"), 5)],
        [
            "all frames, a failure at 180 deg and E_t = ‖t‖: E_t / E_q mean / E_q median / E_P",
            f"{format_number(summary.get('e_t_all'), 4)} / {format_number(summary.get('e_q_deg_all'), 3)} / "
            f"{format_number(summary.get('e_q_deg_median_all'), 3)} / {format_number(summary.get('e_pose_all'), 5)}",
        ],
        ["SPEED+ score, no thresholds (= E_P)", format_number(summary.get("speed_score"), 5)],
        ["SPEED+ score, with precision thresholds", format_number(summary.get("speed_score_thresholded"), 5)],
        [
            "PnP failures",
            f"{summary.get('pose_failures', 0)} of {summary.get('frames', 0)} "
            f"({format_number(100.0 * float(summary.get('failure_rate') or 0.0), 2)} %); {reasons}",
        ],
    ]
    return markdown_table(["quantity", "value"], rows)


_HEADER_LINES = (
    ("setup", "Setup (config)"),
    ("checkpoint", "Checkpoint"),
    ("dataset", "Dataset"),
    ("format", "Format / source"),
    ("split", "Split"),
    ("sequences", "Sequences"),
    ("frames", "Frames evaluated"),
    ("views", "Network views"),
    ("window", "Temporal window"),
    ("camera", "Camera used for PnP"),
    ("created", "Written"),
)


def _header_section(info: dict[str, Any], notes: list[str]) -> list[str]:
    lines = [f"# {info.get('title', 'spacepose evaluation')}", ""]
    lines += [f"- {label}: {info[key]}" for key, label in _HEADER_LINES if key in info]
    lines.append("")
    for note in notes:
        lines += [f"> **Note.** {note}", ""]
    return lines


def _summary_section(summary: dict[str, Any] | None, failure_reasons: dict[str, int]) -> list[str]:
    if summary is None:
        failed = sum(failure_reasons.values())
        reasons = ", ".join(f"{k}: {v}" for k, v in sorted(failure_reasons.items())) or "none"
        return ["## Predictions", "", f"PnP found no pose for {failed} frames ({reasons}).", ""]
    return [
        "## Keypoints and pose",
        "",
        "PCK@k counts a labelled keypoint as correct when its error is below k % of the diagonal of a",
        "keypoint bounding box: the box of the predicted keypoints (as the paper states) or of the",
        "ground-truth keypoints (common practice). PCK is pooled over all labelled keypoints; pose",
        "errors are means over the frames with a pose (PnP failures are counted separately).",
        "",
        _main_table(summary),
        "",
        "Mean of per-frame PCK@10: "
        f"{format_number(summary.get('pck10_pred_frame_mean'), 2)} % (predicted box), "
        f"{format_number(summary.get('pck10_gt_frame_mean'), 2)} % (ground-truth box).",
        "",
        "## Pose errors",
        "",
        _pose_table(summary, failure_reasons),
        "",
    ]


def _rows_table(rows: list[dict[str, Any]], columns: list[tuple[str, str, int]]) -> str:
    """A markdown table of dict rows; columns: (key, header, digits)."""
    return markdown_table([h for _, h, _ in columns], [[r[k] for k, _, _ in columns] for r in rows],
                          digits=[d for _, _, d in columns])


def _sequence_section(rows: list[dict[str, Any]]) -> list[str]:
    columns = [("sequence", "sequence", 0), ("frames", "frames", 0), ("pck10_pred", "PCK@10 pred (%)", 2),
               ("pck10_gt", "PCK@10 gt (%)", 2), ("pck5_pred", "PCK@5 pred (%)", 2), ("e_t", "E_t (m)", 4),
               ("e_q_deg", "E_q (deg)", 2), ("e_pose", "E_P", 4), ("pose_failures", "failures", 0)]
    return ["## Per-sequence PCK@10 (the paper's Figure 4)", "", "![per-sequence PCK@10](per_sequence_pck.png)", "",
            _rows_table(rows, columns), ""]


def _filtering_section(rows: list[dict[str, Any]]) -> list[str]:
    columns = [("setup", "Setup", 0), ("data_pct", "Data (%)", 2), ("frames", "frames", 0), ("pck10", "PCK@10 (%)", 2),
               ("e_t", "E_t (m)", 4), ("e_q_deg", "E_q (deg)", 2), ("e_pose", "E_P", 4)]
    return ["## PCK filtering (the paper's Table 3)", "",
            "Metrics on the frames whose per-frame PCK@10 (predicted-keypoint box) exceeds a threshold.", "",
            _rows_table(rows, columns), ""]


def _distance_section(rows: list[dict[str, Any]]) -> list[str]:
    columns = [("bin", "bin", 0), ("range_m", "range (m)", 0), ("frames", "frames", 0), ("data_pct", "Data (%)", 2),
               ("pck10_pred", "PCK@10 pred (%)", 2), ("pck10_gt", "PCK@10 gt (%)", 2), ("e_t", "E_t (m)", 4),
               ("e_t_rel", "E_t/‖t‖", 5), ("e_q_deg", "E_q (deg)", 2), ("e_pose", "E_P", 4),
               ("failure_rate", "failure rate", 3)]
    return ["## Errors against distance", "", "Bins of the ground-truth range ‖t‖ in metres.", "",
            _rows_table(rows, columns), ""]


def _overlay_section(overlay_files: list[str]) -> list[str]:
    lines = [
        "## Qualitative results (the paper's Figure 3)",
        "",
        "Ground truth in green, the estimate in pink: the projected box of the 3D keypoints, the body",
        "axes and the keypoints (dots: ground truth, rings where occluded; crosses: predictions, tilted where",
        "PnP rejected them).",
        "",
    ]
    return lines + [f"![{Path(f).stem}]({f})" for f in overlay_files] + [""]


def _files_section(with_tables: bool, with_overlays: bool) -> list[str]:
    lines = [
        "## Files",
        "",
        "- `metrics.json`: every number above, with dataset, split and checkpoint",
        "- `predictions.csv`: poses in the SPARK submission schema (nan where PnP failed)",
        "- `keypoints.csv`: predicted keypoints (image px), confidences and PnP inliers per frame",
    ]
    if with_tables:
        lines += [
            "- `per_sequence.csv`, `per_sequence_pck.png`: per-sequence metrics",
            "- `pck_filtering.csv`: the PCK filtering table",
            "- `by_distance.csv`: errors against distance",
        ]
    if with_overlays:
        lines.append("- `overlays/`: qualitative overlays")
    return lines


def evaluation_report_md(
    info: dict[str, Any],
    summary: dict[str, Any] | None,
    failure_reasons: dict[str, int],
    sequence_rows: list[dict[str, Any]],
    filtering_rows: list[dict[str, Any]],
    distance_rows: list[dict[str, Any]],
    overlay_files: list[str],
    notes: list[str],
) -> str:
    """The text of report.md: every table in markdown, the figures linked by relative path.

    info: {"title", "checkpoint", "setup", "dataset", "format", "source", "split", "frames",
    "sequences", "views", "camera", "created"}; summary: ``metrics.summarize`` output (None when there are no
    labels); the row lists as written to the CSV files; overlay_files: paths relative to report.md.
    """
    lines = _header_section(info, notes) + _summary_section(summary, failure_reasons)
    if sequence_rows:
        lines += _sequence_section(sequence_rows)
    if filtering_rows:
        lines += _filtering_section(filtering_rows)
    if distance_rows:
        lines += _distance_section(distance_rows)
    if overlay_files:
        lines += _overlay_section(overlay_files)
    lines += _files_section(bool(sequence_rows), bool(overlay_files))
    return "\n".join(lines) + "\n"
