"""Metrics against hand-computed cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from spacepose import metrics
from spacepose.geometry import quat_from_axis_angle

IDENTITY = np.array([[0.0, 0.0, 0.0, 1.0]])


def test_identity_pose_has_zero_errors() -> None:
    t = np.array([[0.3, -0.2, 6.0]])
    e = metrics.pose_errors(IDENTITY, t, IDENTITY, t)
    for value in (e.e_t, e.e_t_rel, e.e_q_rad, e.e_q_deg, e.e_pose, e.speed, e.speed_thresholded):
        assert value.shape == (1,)
        assert value[0] == pytest.approx(0.0, abs=1e-12)


def test_ninety_degree_rotation() -> None:
    q = quat_from_axis_angle(np.array([[0.0, 0.0, 1.0]]), np.array([math.pi / 2]))
    e = metrics.pose_errors(q, np.array([[0, 0, 5.0]]), IDENTITY, np.array([[0, 0, 5.0]]))
    assert e.e_q_deg[0] == pytest.approx(90.0, abs=1e-9)
    assert e.e_q_rad[0] == pytest.approx(math.pi / 2, abs=1e-12)
    assert e.e_pose[0] == pytest.approx(math.pi / 2, abs=1e-12)


def test_sign_flip_and_scale_are_the_same_rotation() -> None:
    q = quat_from_axis_angle(np.array([[1.0, 2.0, -0.5]]), np.array([1.1]))
    assert metrics.rotation_error(-q, q)[0] == pytest.approx(0.0, abs=1e-7)
    assert metrics.rotation_error(3.0 * q, q)[0] == pytest.approx(0.0, abs=1e-7)
    assert metrics.rotation_error(-2.0 * q, IDENTITY)[0] == pytest.approx(1.1, abs=1e-9)


def test_translation_error_and_pose_score() -> None:
    t_gt = np.array([[0.0, 0.0, 10.0], [0.0, 0.0, 4.0]])
    t_pred = np.array([[0.3, 0.4, 10.0], [0.0, 0.0, 5.0]])
    e = metrics.pose_errors(np.vstack([IDENTITY, IDENTITY]), t_pred, np.vstack([IDENTITY, IDENTITY]), t_gt)
    np.testing.assert_allclose(e.e_t, [0.5, 1.0])
    np.testing.assert_allclose(e.e_t_rel, [0.05, 0.25])
    np.testing.assert_allclose(e.e_pose, [0.05, 0.25])


def test_speed_thresholds_zero_errors_below_precision_only() -> None:
    small_angle = np.deg2rad(0.1)  # below 0.169 deg
    big_angle = np.deg2rad(0.2)
    q_pred = quat_from_axis_angle(np.array([[0, 1.0, 0]] * 2), np.array([small_angle, big_angle]))
    t_gt = np.array([[0, 0, 10.0], [0, 0, 10.0]])
    t_pred = t_gt + np.array([[0.01, 0, 0], [0.03, 0, 0]])  # speed_t 1e-3 (below 2.173e-3) and 3e-3
    e = metrics.pose_errors(q_pred, t_pred, np.vstack([IDENTITY, IDENTITY]), t_gt)
    np.testing.assert_allclose(e.speed, [small_angle + 1e-3, big_angle + 3e-3], rtol=1e-6)
    np.testing.assert_allclose(e.speed_thresholded, [0.0, big_angle + 3e-3], rtol=1e-6)
    # E_P is the score without thresholds.
    np.testing.assert_allclose(e.e_pose, e.speed)


def test_failed_estimates_are_nan_not_errors() -> None:
    nan_q = np.full((1, 4), np.nan)
    zero_q = np.zeros((1, 4))
    assert np.isnan(metrics.rotation_error(nan_q, IDENTITY)[0])
    assert np.isnan(metrics.rotation_error(zero_q, IDENTITY)[0])


def _square_frame() -> tuple[np.ndarray, np.ndarray]:
    """Ground truth: 4 corners of a 30 x 40 box (diagonal 50 px)."""
    gt = np.array([[[0.0, 0.0], [30.0, 0.0], [30.0, 40.0], [0.0, 40.0]]])
    return gt, np.ones((1, 4), bool)


def test_pck_known_errors_gt_box() -> None:
    gt, vis = _square_frame()
    # Errors 0.4, 2.0, 4.0 and 6.0 px against a 50 px diagonal: limits 0.5, 2.5 and 5 px.
    offsets = np.array([[0.4, 0.0], [0.0, 2.0], [-4.0, 0.0], [0.0, 6.0]])
    pred = gt + offsets
    correct = metrics.pck_correct(pred, gt, vis, (1, 5, 10), "gt")
    assert correct.shape == (1, 4, 3)
    np.testing.assert_array_equal(correct[0].sum(axis=0), [1, 2, 3])


def test_pck_normalisations_differ_when_the_predicted_box_is_larger() -> None:
    gt, vis = _square_frame()
    # One keypoint 40 px away from its place stretches the predicted box: diagonal sqrt(30^2+80^2).
    pred = gt.copy()
    pred[0, 3] += [0.0, 40.0]
    pred[0, 0] += [0.0, 5.2]  # 5.2 px: wrong at 10 % of 50 (gt box), right at 10 % of 85.4 (pred box)
    fm = metrics.frame_metrics(
        pred, gt, vis, IDENTITY, np.array([[0, 0, 5.0]]), IDENTITY, np.array([[0, 0, 5.0]]), [True], ["s"]
    )
    j = fm.thresholds.index(10.0)
    assert fm.pck["gt"][0, j] == pytest.approx(50.0)  # keypoints 1 and 2 exact
    assert fm.pck["pred"][0, j] == pytest.approx(75.0)
    summary = metrics.summarize(fm)
    assert summary["pck10_gt"] == pytest.approx(50.0)
    assert summary["pck10_pred"] == pytest.approx(75.0)


def test_only_labelled_keypoints_count_and_pooling_differs_from_frame_mean() -> None:
    gt = np.zeros((2, 4, 2))
    gt[:, :, 0] = [0, 100, 100, 0]
    gt[:, :, 1] = [0, 0, 100, 100]
    pred = gt.copy()
    vis = np.array([[True, True, True, True], [True, True, False, False]])
    pred[0, 0] += 50.0  # frame 0: 3 of 4 correct
    pred[1, 2] += 80.0  # unlabelled in frame 1: must not count; frame 1: 2 of 2 correct
    fm = metrics.frame_metrics(
        pred, gt, vis, np.vstack([IDENTITY] * 2), np.tile([0, 0, 5.0], (2, 1)), np.vstack([IDENTITY] * 2),
        np.tile([0, 0, 5.0], (2, 1)), [True, True], ["a", "b"],
    )
    s = metrics.summarize(fm)
    assert s["pck10_gt"] == pytest.approx(100.0 * 5 / 6)  # pooled over 6 labelled keypoints
    assert s["pck10_gt_frame_mean"] == pytest.approx((75.0 + 100.0) / 2)


def _evaluation(pck_fracs: list[float], distances: list[float], success: list[bool]) -> metrics.FrameMetrics:
    """Frames of 8 keypoints with the given fraction exactly right (others 1000 px off)."""
    frames = len(pck_fracs)
    gt = np.tile(np.stack([np.arange(8) * 10.0, (np.arange(8) % 2) * 50.0], axis=1), (frames, 1, 1))
    pred = gt.copy()
    for i, frac in enumerate(pck_fracs):
        wrong = 8 - int(round(frac * 8))
        pred[i, :wrong] += 1000.0
    t_gt = np.array([[0.0, 0.0, d] for d in distances])
    t_pred = t_gt + [0.1, 0.0, 0.0]
    q = np.tile(IDENTITY, (frames, 1))
    return metrics.frame_metrics(pred, gt, np.ones((frames, 8), bool), q, t_pred, q, t_gt, success, ["s"] * frames)


def test_pck_filtering_table_keeps_the_right_frames() -> None:
    # gt normalisation: the box of the exact ground truth, so kept frames are known exactly.
    fm = _evaluation([1.0, 1.0, 0.75, 0.375, 0.125], [4.0, 6.0, 9.0, 10.0, 10.0], [True] * 5)
    rows = {r["setup"]: r for r in metrics.pck_filtering(fm, normalisation="gt")}
    assert rows["No filtering"]["frames"] == 5
    assert rows["PCK>12.5"]["frames"] == 4  # 12.5 % is not > 12.5
    assert rows["PCK>50"]["frames"] == 3
    assert rows["PCK>90"]["frames"] == 2
    assert rows["PCK>90"]["data_pct"] == pytest.approx(40.0)
    assert rows["PCK>90"]["pck10"] == pytest.approx(100.0)
    assert rows["PCK>50"]["pck10"] == pytest.approx(100.0 * (8 + 8 + 6) / 24)
    # E_t/||t|| differs per frame, so E_P follows the kept distances.
    assert rows["PCK>90"]["e_pose"] == pytest.approx(np.mean([0.1 / 4.0, 0.1 / 6.0]))


def test_failures_are_counted_and_left_out_of_pose_means() -> None:
    fm = _evaluation([1.0, 1.0, 1.0], [4.0, 6.0, 9.0], [True, False, True])
    s = metrics.summarize(fm)
    assert s["pose_failures"] == 1
    assert s["failure_rate"] == pytest.approx(1 / 3)
    assert s["posed_frames"] == 2
    assert s["e_t"] == pytest.approx(0.1)
    assert s["e_pose"] == pytest.approx(np.mean([0.1 / 4.0, 0.1 / 9.0]))


def test_strict_means_count_each_failure_at_the_worst_values() -> None:
    fm = _evaluation([1.0, 1.0, 1.0], [4.0, 6.0, 9.0], [True, False, True])
    s = metrics.summarize(fm)
    assert s["e_t_all"] == pytest.approx((0.1 + 6.0 + 0.1) / 3)  # the failure at E_t = ||t||
    assert s["e_pose_all"] == pytest.approx((0.1 / 4.0 + math.pi + 1.0 + 0.1 / 9.0) / 3)
    assert s["e_q_deg_all"] == pytest.approx((s["e_q_deg"] * 2 + 180.0) / 3)
    assert s["e_q_deg_median_all"] == pytest.approx(s["e_q_deg"])  # two equal posed frames, one failure
    none_failed = metrics.summarize(_evaluation([1.0, 1.0], [4.0, 6.0], [True, True]))
    assert none_failed["e_pose_all"] == pytest.approx(none_failed["e_pose"])


def test_by_distance_bins() -> None:
    fm = _evaluation([1.0] * 4, [4.0, 6.0, 7.9, 9.0], [True, True, False, True])
    rows = metrics.by_distance(fm)
    assert [r["bin"] for r in rows] == ["close", "mid", "far"]
    assert [r["frames"] for r in rows] == [1, 2, 1]
    assert rows[1]["failure_rate"] == pytest.approx(0.5)
    assert rows[0]["e_t_rel"] == pytest.approx(0.1 / 4.0)
    custom = metrics.by_distance(fm, edges=(7.0,))
    assert [r["frames"] for r in custom] == [2, 2]
    with pytest.raises(ValueError):
        metrics.distance_bins((8.0, 5.0))


def test_per_sequence_groups_frames() -> None:
    fm = _evaluation([1.0, 0.5, 0.5], [5.0, 5.0, 5.0], [True] * 3)
    fm.sequence = np.array(["A", "B", "B"], dtype=object)
    groups = dict(metrics.per_sequence(fm))
    assert list(groups) == ["A", "B"]
    assert groups["A"]["frames"] == 1 and groups["B"]["frames"] == 2
    assert groups["B"]["pck10_gt"] == pytest.approx(50.0)
