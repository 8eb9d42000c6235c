"""Report files: JSON, CSV, the submission and keypoints CSVs of ``Predictions`` and reading them back.

Every writer goes through a temporary file in the target's folder and ``os.replace``
(``spacepose.atomic``), so a report folder never holds a half-written file.
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

from spacepose.atomic import atomic_write_text
from spacepose.data.records import DataError
from spacepose.inference.predictions import Predictions

# The SPARK-2024 stream 2 submission schema, in this order.
PREDICTION_COLUMNS = ("filename", "sequence", "Tx", "Ty", "Tz", "Qx", "Qy", "Qz", "Qw")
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
    kp{i}_u, kp{i}_v (image px), kp{i}_conf, kp{i}_inlier for each keypoint, and last
    view_spread_deg where the predictions have it (``eval.view_spread``)."""
    n = predictions.keypoints.shape[1]
    header = ["filename", "sequence", "frame", "pose_success", "reason", "reprojection_px",
              "box_xmin", "box_ymin", "box_xmax", "box_ymax"]
    for i in range(n):
        header += [f"kp{i}_u", f"kp{i}_v", f"kp{i}_conf", f"kp{i}_inlier"]
    spread = predictions.view_spread_deg
    if spread is not None:
        header.append("view_spread_deg")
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
        if spread is not None:
            row.append(float(spread[f]))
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


# ----------------------------------------------------------------------------------------------
# Plots


# ----------------------------------------------------------------------------------------------
# Overlays


# ----------------------------------------------------------------------------------------------
# The evaluation report


