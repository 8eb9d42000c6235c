"""PnP: exact recovery, outlier rejection, and failures flagged rather than raised."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from spacepose import pose as pose_module
from spacepose.config import EvalConfig
from spacepose.data.records import Camera
from spacepose.geometry import project_points, quat_normalize, quat_to_matrix
from spacepose.pose import solve_pose, solve_poses

K = np.array([[900.0, 0.0, 330.0], [0.0, 910.0, 250.0], [0.0, 0.0, 1.0]])
DISTORTION = np.array([-0.18, 0.06, 0.0012, -0.0008, 0.01])


def _keypoints_3d(seed: int = 0, n: int = 10) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-0.6, 0.6, (n, 3))


def _random_pose(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    q = quat_normalize(rng.normal(size=4))
    t = np.array([rng.uniform(-0.4, 0.4), rng.uniform(-0.3, 0.3), rng.uniform(4.0, 9.0)])
    return q, t


def _rotation_error_deg(q_a: np.ndarray, q_b: np.ndarray) -> float:
    # Through the relative rotation matrix: arccos of a dot product cannot resolve 1e-6 deg.
    relative = quat_to_matrix(q_a).T @ quat_to_matrix(q_b)
    return float(np.degrees(np.linalg.norm(cv2.Rodrigues(relative)[0])))


@pytest.mark.parametrize("dist", [np.zeros(0), DISTORTION], ids=["pinhole", "distorted"])
def test_exact_keypoints_give_the_exact_pose(dist: np.ndarray) -> None:
    rng = np.random.default_rng(1)
    camera = Camera(K=K, dist=dist, width=660, height=500)
    points = _keypoints_3d()
    for _ in range(5):
        q, t = _random_pose(rng)
        uv = project_points(q, t, points, K, dist)
        estimate = solve_pose(uv, np.ones(len(points)), points, camera, EvalConfig())
        assert estimate.success, estimate.reason
        assert np.linalg.norm(estimate.t - t) < 1e-6
        assert _rotation_error_deg(estimate.q, q) < 1e-6
        assert estimate.inliers.all()
        assert estimate.reprojection_px < 1e-4


def test_ransac_rejects_two_gross_outliers() -> None:
    rng = np.random.default_rng(2)
    camera = Camera(K=K, dist=DISTORTION, width=660, height=500)
    points = _keypoints_3d(seed=3)
    q, t = _random_pose(rng)
    uv = project_points(q, t, points, K, DISTORTION) + rng.normal(0.0, 0.5, (10, 2))
    uv[2] += [60.0, -25.0]
    uv[7] += [-45.0, 70.0]
    estimate = solve_pose(uv, np.ones(10), points, camera, EvalConfig())
    assert estimate.success
    expected = np.ones(10, bool)
    expected[[2, 7]] = False
    np.testing.assert_array_equal(estimate.inliers, expected)
    assert np.linalg.norm(estimate.t - t) < 0.05 * np.linalg.norm(t)
    assert _rotation_error_deg(estimate.q, q) < 2.0
    # Without RANSAC's rejection (a huge threshold) the same outliers drag the pose away.
    loose = solve_pose(uv, np.ones(10), points, camera, EvalConfig(ransac_reprojection_px=1e4))
    assert np.linalg.norm(loose.t - t) > np.linalg.norm(estimate.t - t)


def test_inlier_threshold_scales_with_the_crop() -> None:
    # A close-up: the body spans ~600 px, keypoint errors of ~1.5 % of its crop (12 px) are normal
    # precision there; a fixed 5 px threshold calls them outliers, the crop-scaled one does not.
    big_k = np.array([[4000.0, 0.0, 640.0], [0.0, 4000.0, 360.0], [0.0, 0.0, 1.0]])
    camera = Camera(K=big_k, dist=np.zeros(0), width=1280, height=720)
    points = _keypoints_3d()
    rng = np.random.default_rng(7)
    q, t = _random_pose(rng)
    uv = project_points(q, t, points, big_k)
    crop_diagonal = float(np.linalg.norm(uv.max(axis=0) - uv.min(axis=0))) * 1.25
    noisy = uv + rng.normal(0.0, 0.01 * crop_diagonal / np.sqrt(2), uv.shape)
    cfg = EvalConfig()
    assert pose_module.inlier_threshold(cfg, crop_diagonal) == pytest.approx(cfg.ransac_reprojection_crop * crop_diagonal)
    assert pose_module.inlier_threshold(cfg, 10.0) == cfg.ransac_reprojection_px  # the px floor
    assert pose_module.inlier_threshold(cfg, None) == cfg.ransac_reprojection_px
    fixed = solve_pose(noisy, np.ones(10), points, camera, cfg)
    scaled = solve_pose(noisy, np.ones(10), points, camera, cfg, crop_diagonal=crop_diagonal)
    assert scaled.success and scaled.inliers.sum() >= 9
    assert not fixed.success or fixed.inliers.sum() < scaled.inliers.sum()
    batch = solve_poses(noisy[None], np.ones((1, 10)), points, camera, cfg, crop_diagonals=np.array([crop_diagonal]))
    np.testing.assert_array_equal(batch.inliers[0], scaled.inliers)
    with pytest.raises(ValueError, match="crop diagonals"):
        solve_poses(noisy[None], np.ones((1, 10)), points, camera, cfg, crop_diagonals=np.ones(2))


def test_low_confidence_keypoints_are_dropped_but_four_are_kept() -> None:
    conf = np.array([0.9, 0.05, 0.8, 0.01, 0.02, 0.03, 0.04, 0.06])
    keep = pose_module.select_keypoints(np.zeros((8, 2)), conf, min_confidence=0.1)
    np.testing.assert_array_equal(np.flatnonzero(keep), [0, 1, 2, 7])  # the two confident + the best two
    conf[:] = 0.5
    assert pose_module.select_keypoints(np.zeros((8, 2)), conf, 0.1).all()


def test_gross_outlier_with_low_confidence_is_ignored() -> None:
    rng = np.random.default_rng(4)
    camera = Camera(K=K, dist=np.zeros(0), width=660, height=500)
    points = _keypoints_3d()
    q, t = _random_pose(rng)
    uv = project_points(q, t, points, K)
    uv[4] += 300.0
    conf = np.ones(10)
    conf[4] = 0.01
    estimate = solve_pose(uv, conf, points, camera, EvalConfig())
    assert estimate.success and not estimate.inliers[4]
    assert np.linalg.norm(estimate.t - t) < 1e-6


@pytest.mark.parametrize("dist", [np.zeros(0), DISTORTION], ids=["pinhole", "distorted"])
def test_weighted_refinement_with_equal_weights_is_opencvs(dist: np.ndarray) -> None:
    rng = np.random.default_rng(11)
    points = _keypoints_3d(seed=12)
    q, t = _random_pose(rng)
    rvec = cv2.Rodrigues(quat_to_matrix(q))[0].ravel()
    uv = project_points(q, t, points, K, dist) + rng.normal(0.0, 0.7, (10, 2))
    start = (rvec + 0.02, t + np.array([0.03, -0.02, 0.2]))
    distortion = dist if dist.size else None
    r_cv, t_cv = pose_module._refine(points, uv, K, distortion, *start)
    for scale in (1.0, 0.3):  # only the weights' ratios matter
        r_w, t_w = pose_module.refine_weighted(points, uv, np.full(10, scale), K, distortion, *start)
        np.testing.assert_allclose(r_w, r_cv, atol=1e-7)
        np.testing.assert_allclose(t_w, t_cv, atol=1e-6)


def test_an_unsure_inlier_pulls_the_confidence_weighted_pose_less() -> None:
    """One keypoint 6 px off but within RANSAC's threshold: with its peak at 0.1 against 0.9 for
    the exact others, the weighted refinement lands nearer the true pose than the uniform one."""
    rng = np.random.default_rng(5)
    camera = Camera(K=K, dist=np.zeros(0), width=660, height=500)
    points = _keypoints_3d(seed=6)
    q, t = _random_pose(rng)
    uv = project_points(q, t, points, K)
    uv[3] += [4.0, -4.5]
    conf = np.full(10, 0.9)
    conf[3] = 0.1
    cfg = EvalConfig(ransac_reprojection_px=20.0, min_confidence=0.0)
    uniform = solve_pose(uv, conf, points, camera, dataclasses.replace(cfg, refine_weights="uniform"))
    weighted = solve_pose(uv, conf, points, camera, cfg)
    assert uniform.inliers[3] and weighted.inliers[3]
    assert _rotation_error_deg(weighted.q, q) < 0.2 * _rotation_error_deg(uniform.q, q)
    assert np.linalg.norm(weighted.t - t) < 0.2 * np.linalg.norm(uniform.t - t)


def test_failures_are_flagged_not_raised() -> None:
    camera = Camera(K=K, dist=np.zeros(0), width=660, height=500)
    points = _keypoints_3d()
    q, t = _random_pose(np.random.default_rng(5))
    uv = project_points(q, t, points, K)
    three = solve_pose(uv[:3], np.ones(3), points[:3], camera, EvalConfig())
    assert not three.success and three.reason == pose_module.FEW_KEYPOINTS
    assert np.all(np.isnan(three.q)) and np.all(np.isnan(three.t)) and not three.inliers.any()

    holes = uv.copy()
    holes[:7] = np.nan
    nan_case = solve_pose(holes, np.ones(10), points, camera, EvalConfig())
    assert not nan_case.success and nan_case.reason == pose_module.FEW_KEYPOINTS
    nan_conf = solve_pose(uv, np.full(10, np.nan), points, camera, EvalConfig())
    assert not nan_conf.success

    # A body close behind the camera: its projections fit no pose in front of it.
    behind = project_points(q, np.array([0.1, -0.1, -1.5]), points, K)
    result = solve_pose(behind, np.ones(10), points, camera, EvalConfig())
    assert not result.success and result.reason
    assert np.all(np.isnan(result.t))


def test_a_solver_pose_behind_the_camera_is_rejected(monkeypatch: pytest.MonkeyPatch) -> None:
    camera = Camera(K=K, dist=np.zeros(0), width=660, height=500)
    points = _keypoints_3d()
    q = np.array([0.0, 0.0, 0.0, 1.0])
    t_behind = np.array([0.0, 0.0, -5.0])
    uv = project_points(q, t_behind, points, K)  # consistent with the behind pose: all inliers

    def fake_ransac(*args, **kwargs):  # what a solver might return for mirrored data
        return True, np.zeros((3, 1)), t_behind.reshape(3, 1), np.arange(10).reshape(-1, 1)

    monkeypatch.setattr(pose_module.cv2, "solvePnPRansac", fake_ransac)
    result = solve_pose(uv, np.ones(10), points, camera, EvalConfig(refine=False))
    assert not result.success and result.reason == pose_module.BEHIND_CAMERA


def test_results_are_reproducible_and_do_not_depend_on_previous_frames() -> None:
    rng = np.random.default_rng(6)
    camera = Camera(K=K, dist=np.zeros(0), width=660, height=500)
    points = _keypoints_3d()
    q, t = _random_pose(rng)
    uv = project_points(q, t, points, K) + rng.normal(0, 1.0, (10, 2))
    uv[[1, 4, 6]] += rng.uniform(-90.0, 90.0, (3, 2))
    first = solve_pose(uv, np.ones(10), points, camera, EvalConfig())
    cv2.randu(np.zeros(100), 0, 1)  # advance OpenCV's global RNG
    second = solve_pose(uv, np.ones(10), points, camera, EvalConfig())
    assert first.success
    np.testing.assert_array_equal(first.t, second.t)
    np.testing.assert_array_equal(first.inliers, second.inliers)


def test_batched_helper_matches_single_frames_and_counts_failures() -> None:
    rng = np.random.default_rng(7)
    camera = Camera(K=K, dist=DISTORTION, width=660, height=500)
    points = _keypoints_3d()
    poses = [_random_pose(rng) for _ in range(4)]
    uv = np.stack([project_points(q, t, points, K, DISTORTION) for q, t in poses])
    conf = np.ones((4, 10))
    uv[2, :8] = np.nan
    batch = solve_poses(uv, conf, points, camera, EvalConfig())
    assert batch.q.shape == (4, 4) and batch.t.shape == (4, 3) and batch.inliers.shape == (4, 10)
    np.testing.assert_array_equal(batch.success, [True, True, False, True])
    assert batch.failure_counts() == {pose_module.FEW_KEYPOINTS: 1}
    single = solve_pose(uv[3], conf[3], points, camera, EvalConfig())
    np.testing.assert_array_equal(batch.t[3], single.t)
    with pytest.raises(ValueError):
        solve_poses(uv[0], conf[0], points, camera, EvalConfig())


def test_the_paper_presets_opencv_defaults_recover_poses_and_reject_outliers() -> None:
    from spacepose.config import load_config

    paper = load_config("paper").eval
    assert (paper.pnp_solver, paper.refine, paper.min_confidence) == ("iterative", False, 0.0)
    rng = np.random.default_rng(4)
    camera = Camera(K=K, dist=DISTORTION, width=660, height=500)
    points = _keypoints_3d(seed=5)
    q, t = _random_pose(rng)
    uv = project_points(q, t, points, K, DISTORTION)
    exact = solve_pose(uv, np.ones(10), points, camera, paper)
    assert exact.success and np.linalg.norm(exact.t - t) < 1e-4 and _rotation_error_deg(exact.q, q) < 1e-3
    noisy = uv + rng.normal(0.0, 0.5, (10, 2))
    noisy[4] += [90.0, 40.0]
    estimate = solve_pose(noisy, np.full(10, 0.01), points, camera, paper)  # low peaks: still all used
    assert estimate.success and not estimate.inliers[4] and estimate.inliers.sum() == 9
    assert _rotation_error_deg(estimate.q, q) < 2.0


# --------------------------------------------------------------------------------------------------
# eval.pnp_checks: "opencv" (the paper preset) hands everything to OpenCV and keeps its answer

# cv2.solvePnPRansac's defaults, from its documentation: useExtrinsicGuess false,
# iterationsCount 100, reprojectionError 8.0, confidence 0.99, flags SOLVEPNP_ITERATIVE.
OPENCV_DEFAULTS = {"iterationsCount": 100, "reprojectionError": 8.0, "confidence": 0.99, "flags": cv2.SOLVEPNP_ITERATIVE}


def _record_ransac(monkeypatch: pytest.MonkeyPatch, answer=None) -> list:
    """Replace cv2.solvePnPRansac by a wrapper recording (args, kwargs); it returns OpenCV's own
    result, or ``answer`` when given."""
    calls = []
    real = cv2.solvePnPRansac

    def wrapper(*args, **kwargs):
        calls.append((args, kwargs))
        return answer if answer is not None else real(*args, **kwargs)

    monkeypatch.setattr(pose_module.cv2, "solvePnPRansac", wrapper)
    return calls


def test_presets_pnp_checks():
    from spacepose.config import ConfigError, load_config

    assert load_config("paper").eval.pnp_checks == "opencv"
    assert load_config("paper-plus").eval.pnp_checks == "spacepose" and load_config("cpu").eval.pnp_checks == "spacepose"
    assert EvalConfig().pnp_checks == "spacepose"
    with pytest.raises(ConfigError, match="eval.min_confidence = 0.1 drops keypoints, which eval.pnp_checks = opencv"):
        load_config("paper", ["eval.min_confidence=0.1"])


def test_paper_calls_opencv_with_its_defaults_on_every_keypoint(monkeypatch: pytest.MonkeyPatch) -> None:
    from dataclasses import replace

    from spacepose.config import load_config

    paper = load_config("paper").eval
    rng = np.random.default_rng(11)
    camera = Camera(K=K, dist=DISTORTION, width=660, height=500)
    points = _keypoints_3d(seed=3)
    q, t = _random_pose(rng)
    uv = project_points(q, t, points, K, DISTORTION) + rng.normal(0.0, 0.3, (10, 2))
    confidence = np.full(10, 0.8)
    confidence[6] = -0.05  # a negative heatmap peak: spacepose drops it, OpenCV never sees peaks
    calls = _record_ransac(monkeypatch)
    estimate = solve_pose(uv, confidence, points, camera, paper)
    (args, kwargs), = calls
    assert kwargs == OPENCV_DEFAULTS
    assert len(args) == 4 and args[0].shape == (10, 3)  # every keypoint, the negative peak included
    np.testing.assert_array_equal(args[1], uv)
    # The answer is OpenCV's, called with nothing but its defaults.
    monkeypatch.undo()
    cv2.setRNGSeed(0)
    found, _, tvec, inliers = cv2.solvePnPRansac(points, uv, K, DISTORTION)
    assert found and estimate.success
    np.testing.assert_array_equal(estimate.t, tvec.ravel())
    np.testing.assert_array_equal(np.flatnonzero(estimate.inliers), np.sort(inliers.ravel()))
    calls = _record_ransac(monkeypatch)
    solve_pose(uv, confidence, points, camera, replace(paper, pnp_checks="spacepose"))
    assert calls[0][0][0].shape == (9, 3)  # spacepose's check drops the negative peak


def test_paper_keeps_what_spacepose_checks_reject(monkeypatch: pytest.MonkeyPatch) -> None:
    """OpenCV answers a pose behind the camera with 3 inliers: spacepose's recount and depth
    checks reject it, the paper preset returns it as OpenCV gave it."""
    from dataclasses import replace

    from spacepose.config import load_config

    paper = load_config("paper").eval
    camera = Camera(K=K, dist=np.zeros(0), width=660, height=500)
    points = _keypoints_3d()
    t_behind = np.array([0.0, 0.0, -5.0])
    uv = project_points(np.array([0.0, 0.0, 0.0, 1.0]), t_behind, points, K)
    answer = (True, np.zeros((3, 1)), t_behind.reshape(3, 1), np.array([[0], [2], [5]], dtype=np.int32))
    _record_ransac(monkeypatch, answer)
    kept = solve_pose(uv, np.ones(10), points, camera, paper)
    assert kept.success and kept.reason == ""
    np.testing.assert_array_equal(kept.t, t_behind)
    np.testing.assert_array_equal(np.flatnonzero(kept.inliers), [0, 2, 5])
    checked = solve_pose(uv, np.ones(10), points, camera, replace(paper, pnp_checks="spacepose"))
    assert not checked.success and checked.reason == pose_module.FEW_INLIERS
    answer = (True, np.zeros((3, 1)), t_behind.reshape(3, 1), np.arange(10).reshape(-1, 1))
    _record_ransac(monkeypatch, answer)
    assert solve_pose(uv, np.ones(10), points, camera, paper).success
    assert solve_pose(uv, np.ones(10), points, camera, replace(paper, pnp_checks="spacepose")).reason == pose_module.BEHIND_CAMERA
