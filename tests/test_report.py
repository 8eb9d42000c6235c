"""Report helpers: atomic writers, the submission CSV, markdown tables, plots and overlays."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from spacepose import atomic
from spacepose.data.records import Camera, DataError
from spacepose.geometry import project_points
from spacepose.reports import figures, tables
from spacepose.reports import files as report

CAMERA = Camera(K=np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]]), dist=np.zeros(0), width=320, height=240)
POINTS = 0.4 * np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64)


def test_predictions_csv_round_trip_with_exact_schema(tmp_path: Path) -> None:
    q = np.array([[0.1, 0.2, 0.3, 0.927361849549570], [np.nan] * 4])
    t = np.array([[-0.2417, 0.2181, 4.8947], [np.nan] * 3])
    path = tmp_path / "preds.csv"
    report.write_predictions_csv(path, ["img000_RT001.jpg", "img001_RT001.jpg"], ["RT001", "RT001"], q, t)
    assert path.read_text().splitlines()[0] == "filename,sequence,Tx,Ty,Tz,Qx,Qy,Qz,Qw"
    back = report.read_predictions_csv(path)
    assert back["filename"] == ["img000_RT001.jpg", "img001_RT001.jpg"]
    np.testing.assert_allclose(back["q"][0], q[0], rtol=1e-9)
    np.testing.assert_allclose(back["t"][0], t[0], rtol=1e-9)
    assert np.all(np.isnan(back["t"][1]))  # a failed frame is listed, with nan values
    path.write_text("filename,Tx\nx,1\n")
    with pytest.raises(DataError, match="expected the header"):
        report.read_predictions_csv(path)


def test_json_and_text_writers_are_atomic_and_nan_safe(tmp_path: Path) -> None:
    path = tmp_path / "sub" / "metrics.json"
    report.write_json(path, {"a": float("nan"), "b": np.float32(1.5), "c": np.arange(2), "d": Path("/x")})
    assert json.loads(path.read_text()) == {"a": None, "b": 1.5, "c": [0, 1], "d": "/x"}
    atomic.atomic_write_text(path, "second")
    assert path.read_text() == "second"
    assert [p.name for p in path.parent.iterdir()] == ["metrics.json"]


def test_markdown_table_bolds_the_best_per_column() -> None:
    rows = [["A", 90.0, 0.5], ["B", 95.0, 0.7], ["C", float("nan"), 0.2]]
    bold = tables.best_cells(rows, {1: "max", 2: "min"})
    text = tables.markdown_table(["setup", "pck", "err"], rows, digits=[0, 1, 2], bold=bold)
    lines = text.splitlines()
    assert lines[0] == "| setup | pck | err |"
    assert lines[2] == "| A | 90.0 | 0.50 |"
    assert lines[3] == "| B | **95.0** | 0.70 |"
    assert lines[4] == "| C | n/a | **0.20** |"


def test_per_sequence_plot_is_a_png(tmp_path: Path) -> None:
    path = tmp_path / "pck.png"
    figures.plot_per_sequence_pck(["RT001", "RT002", "RT003"], [90.0, 50.0, float("nan")], path, "test")
    image = cv2.imread(str(path))
    assert image is not None and image.shape[0] > 100 and image.shape[1] > 100


def _colour_pixels(image: np.ndarray, colour: tuple[int, int, int]) -> int:
    return int(np.all(np.abs(image.astype(int) - colour) < 40, axis=2).sum())


def test_overlay_draws_ground_truth_green_and_estimate_pink() -> None:
    image = np.full((240, 320, 3), 10, np.uint8)
    q = np.array([0.2, -0.1, 0.3, 0.93])
    t = np.array([0.1, 0.0, 6.0])
    uv = project_points(q, t, POINTS, CAMERA.K)
    both = figures.draw_overlay(image, CAMERA, POINTS, uv + 1.0, q, t + [0.3, 0, 0], q, t, uv, np.ones(8, bool), "frame")
    assert both.shape == (figures.OVERLAY_SIDE, figures.OVERLAY_SIDE, 3) and both.dtype == np.uint8
    assert _colour_pixels(both, figures.GT_COLOUR) > 500
    assert _colour_pixels(both, figures.PRED_COLOUR) > 500
    # A failed estimate (NaN pose) leaves only the ground truth's wireframe and the predicted crosses.
    failed = figures.draw_overlay(image, CAMERA, POINTS, uv + 1.0, np.full(4, np.nan), np.full(3, np.nan), q, t, uv)
    assert _colour_pixels(failed, figures.PRED_COLOUR) < _colour_pixels(both, figures.PRED_COLOUR) / 2
    # A pose behind the camera is not drawn (and does not crash).
    behind = figures.pose_drawing(q, np.array([0.0, 0.0, -6.0]), POINTS, CAMERA)
    assert behind is None


def test_wireframe_is_the_keypoint_box() -> None:
    corners, edges = figures.box_wireframe(POINTS * [1.0, 2.0, 3.0])
    assert corners.shape == (8, 3) and len(edges) == 12
    np.testing.assert_allclose(corners.min(axis=0), [-0.4, -0.8, -1.2])
    lengths = sorted({round(float(np.linalg.norm(corners[a] - corners[b])), 6) for a, b in edges})
    assert lengths == [0.8, 1.6, 2.4]
