"""Keypoints to pose: OpenCV PnP with RANSAC, optional Levenberg-Marquardt refinement.

``solve_pose`` never raises on bad input data: a frame whose keypoints cannot give a pose returns a
``PoseEstimate`` with ``success=False``, NaN ``q`` and ``t``, and a ``reason`` that the evaluation
counts. Only API misuse (wrong shapes) raises ValueError.

``cfg.pnp_checks`` says what surrounds OpenCV's call. "opencv" (the ``paper`` preset: "we follow
the PnP implementation provided in OpenCV"): every keypoint with a finite position goes to
``cv2.solvePnPRansac`` whatever its confidence, and its answer is returned as it is, inliers
included; only a non-finite answer (which no metric can score) is a failure beside OpenCV's own.
"spacepose" (the other presets) adds steps 2 and 5 below.

Steps, for one frame with N keypoints:

1. Keypoints with a non-finite position or confidence are unusable; fewer than 4 usable -> failure.
2. Keypoints with ``confidence < cfg.min_confidence`` are dropped, but the 4 most confident usable
   keypoints are always kept, so that a frame with uniformly weak heatmaps still gets a pose (PnP
   needs 4 points; RANSAC then decides what fits).
3. ``cv2.solvePnPRansac`` with the camera's K and distortion. OpenCV solves its minimal sets with
   EPnP (P3P when exactly 4 points are given) and the final inlier set with the method in ``flags``:
   SQPnP here, a globally optimal solver. Inlier threshold (image px): ``inlier_threshold``, the
   larger of ``cfg.ransac_reprojection_px`` and ``cfg.ransac_reprojection_crop`` x the diagonal of
   the crop the keypoints were read from (when given), since keypoint errors scale with the crop's
   pixel size; ``cfg.ransac_iterations`` iterations, confidence 0.999. OpenCV's RANSAC draws its samples
   from a generator it seeds itself on every call (so results are deterministic); the global OpenCV
   RNG is also re-seeded before every frame (``cv2.setRNGSeed``), so that a frame's result cannot
   depend on the frames solved before it whichever generator a given OpenCV build uses.
4. Levenberg-Marquardt on the RANSAC inliers when ``cfg.refine``: ``cv2.solvePnPRefineLM`` (every
   inlier's reprojection error counts alike) under ``cfg.refine_weights: uniform``; under
   ``confidence`` each inlier's residual is scaled by its heatmap peak before squaring
   (``refine_weighted``), so a keypoint the network is unsure of pulls the pose less.
5. The final inliers are the kept keypoints whose reprojection error under the final pose is below
   the threshold; fewer than 4 -> failure. A pose with t_z <= 0, or with an inlier keypoint behind
   the camera, or non-finite values is a failure too.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import cv2
import numpy as np

from spacepose.config import EvalConfig
from spacepose.data.records import Camera
from spacepose.geometry import matrix_to_quat, project_points, transform_points

MIN_POINTS = 4
# OpenCV's default LM stop (20 iterations, eps DBL_EPSILON on the step) leaves ~1e-6 deg on exact
# data; a few more iterations cost microseconds and reach double precision.
REFINE_CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 50, 1e-15)

# refine_weighted stops once a step lowers the cost by less than this share of it: a few iterations
# from RANSAC's pose, and within 1e-7 rad and 1e-6 m of the optimum in the tests.
WEIGHTED_REFINE_TOLERANCE = 1e-12

# Failure reasons, counted by the evaluation.
FEW_KEYPOINTS = "fewer than 4 usable keypoints"
RANSAC_FAILED = "RANSAC found no pose"
FEW_INLIERS = "fewer than 4 inliers"
BEHIND_CAMERA = "pose behind the camera"
NOT_FINITE = "non-finite pose"


@dataclass(frozen=True)
class PoseEstimate:
    """One frame's pose from keypoints.

    q: (4,) xyzw unit quaternion with w >= 0 (NaN on failure); t: (3,) metres (NaN on failure);
    success: whether a pose was found; inliers: (N,) bool, keypoints consistent with the pose;
    reason: "" on success, else why it failed; reprojection_px: mean reprojection error of the
    inliers in image px (NaN on failure).
    """

    q: np.ndarray
    t: np.ndarray
    success: bool
    inliers: np.ndarray
    reason: str = ""
    reprojection_px: float = float("nan")


def _failure(num_keypoints: int, reason: str) -> PoseEstimate:
    return PoseEstimate(
        q=np.full(4, np.nan), t=np.full(3, np.nan), success=False, inliers=np.zeros(num_keypoints, bool), reason=reason
    )


def select_keypoints(keypoints_2d: np.ndarray, confidence: np.ndarray, min_confidence: float) -> np.ndarray:
    """(N, 2), (N,) -> (N,) bool: the keypoints handed to PnP under "spacepose" checks (see the
    module docstring, step 1-2)."""
    usable = np.all(np.isfinite(keypoints_2d), axis=1) & np.isfinite(confidence)
    keep = usable & (confidence >= min_confidence)
    if keep.sum() < MIN_POINTS and usable.sum() >= MIN_POINTS:
        order = np.argsort(-np.where(usable, confidence, -np.inf), kind="stable")
        keep[order[:MIN_POINTS]] = True
    return keep


def _dist_coeffs(camera: Camera) -> np.ndarray | None:
    dist = np.asarray(camera.dist, dtype=np.float64).ravel()
    return dist if dist.size and np.any(dist) else None


def inlier_threshold(cfg: EvalConfig, crop_diagonal: float | None = None) -> float:
    """RANSAC's inlier threshold in image px for keypoints read from a crop of ``crop_diagonal`` image px."""
    if crop_diagonal is None or not np.isfinite(crop_diagonal):
        return float(cfg.ransac_reprojection_px)
    return float(max(cfg.ransac_reprojection_px, cfg.ransac_reprojection_crop * crop_diagonal))


def solve_pose(
    keypoints_2d: np.ndarray,
    confidence: np.ndarray,
    keypoints_3d: np.ndarray,
    camera: Camera,
    cfg: EvalConfig,
    seed: int = 0,
    crop_diagonal: float | None = None,
) -> PoseEstimate:
    """Pose of the body from N 2D keypoints (image px, with distortion) of its N 3D keypoints.

    keypoints_2d: (N, 2) image px; confidence: (N,) heatmap peaks; keypoints_3d: (N, 3) body frame,
    metres; camera: K and distortion of the images; cfg: thresholds and ``pnp_checks`` (EvalConfig);
    seed: OpenCV RNG seed for RANSAC; crop_diagonal: image px diagonal of the crop the keypoints
    came from (scales the inlier threshold, ``inlier_threshold``). Returns a PoseEstimate; failures
    are flagged, never raised.
    """
    keypoints_2d, confidence, keypoints_3d = _checked_inputs(keypoints_2d, confidence, keypoints_3d)
    n = keypoints_3d.shape[0]
    threshold = inlier_threshold(cfg, crop_diagonal)
    opencv = cfg.pnp_checks == "opencv"
    if opencv:  # every keypoint OpenCV can take (not a NaN position); confidences play no part
        keep = np.all(np.isfinite(keypoints_2d), axis=1)
    else:
        keep = select_keypoints(keypoints_2d, confidence, cfg.min_confidence)
    if keep.sum() < MIN_POINTS:
        return _failure(n, FEW_KEYPOINTS)
    index = np.flatnonzero(keep)
    object_points = np.ascontiguousarray(keypoints_3d[index])
    image_points = np.ascontiguousarray(keypoints_2d[index])
    K = np.asarray(camera.K, dtype=np.float64)
    dist = _dist_coeffs(camera)
    answer = _ransac(object_points, image_points, K, dist, cfg, threshold, seed)
    if isinstance(answer, str):
        return _failure(n, answer)
    rvec, tvec, ransac_inliers = answer
    if not opencv and len(ransac_inliers) < MIN_POINTS:
        return _failure(n, FEW_INLIERS)
    if cfg.refine and cfg.refine_weights == "confidence":
        rvec, tvec = refine_weighted(object_points[ransac_inliers], image_points[ransac_inliers],
                                     confidence[index][ransac_inliers], K, dist, rvec, tvec)
    elif cfg.refine:
        rvec, tvec = _refine(object_points[ransac_inliers], image_points[ransac_inliers], K, dist, rvec, tvec)
    if not (np.all(np.isfinite(rvec)) and np.all(np.isfinite(tvec))):
        return _failure(n, NOT_FINITE)
    R, _ = cv2.Rodrigues(rvec)
    q = matrix_to_quat(R)
    residual = np.linalg.norm(project_points(q, tvec, object_points, K, dist) - image_points, axis=1)
    if opencv:
        inlier_local = np.zeros(len(index), bool)
        inlier_local[ransac_inliers] = True
    else:
        inlier_local = residual < threshold
        reason = _spacepose_checks(q, tvec, object_points, inlier_local)
        if reason:
            return _failure(n, reason)
    inliers = np.zeros(n, bool)
    inliers[index[inlier_local]] = True
    mean_px = float(residual[inlier_local].mean()) if inlier_local.any() else float("nan")
    return PoseEstimate(q=q, t=tvec.copy(), success=True, inliers=inliers, reprojection_px=mean_px)


def _checked_inputs(
    keypoints_2d: np.ndarray, confidence: np.ndarray, keypoints_3d: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The three inputs as float64 arrays; ValueError unless they are (N, 2), (N,) and (N, 3)."""
    keypoints_2d = np.asarray(keypoints_2d, dtype=np.float64)
    confidence = np.asarray(confidence, dtype=np.float64)
    keypoints_3d = np.asarray(keypoints_3d, dtype=np.float64)
    n = keypoints_3d.shape[0]
    if keypoints_3d.shape != (n, 3) or keypoints_2d.shape != (n, 2) or confidence.shape != (n,):
        raise ValueError(
            f"solve_pose expects keypoints_2d (N, 2), confidence (N,), keypoints_3d (N, 3); "
            f"got {keypoints_2d.shape}, {confidence.shape}, {keypoints_3d.shape}"
        )
    return keypoints_2d, confidence, keypoints_3d


def _ransac(
    object_points: np.ndarray, image_points: np.ndarray, K: np.ndarray, dist: np.ndarray | None,
    cfg: EvalConfig, threshold: float, seed: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | str:
    """``cv2.solvePnPRansac`` with ``cfg``'s settings: (rvec (3,), tvec (3,), inlier indices (M,)),
    or the failure reason. Under "opencv" checks the paper preset's settings are OpenCV's defaults."""
    cv2.setRNGSeed(seed)
    try:
        found, rvec, tvec, inliers = cv2.solvePnPRansac(
            object_points,
            image_points,
            K,
            dist,
            iterationsCount=int(cfg.ransac_iterations),
            reprojectionError=threshold,
            confidence=float(cfg.ransac_confidence),
            flags=cv2.SOLVEPNP_SQPNP if cfg.pnp_solver == "sqpnp" else cv2.SOLVEPNP_ITERATIVE,
        )
    except cv2.error:
        # Degenerate configurations (e.g. all points collinear) make OpenCV's solvers throw.
        return RANSAC_FAILED
    if not found:
        return RANSAC_FAILED
    inliers = np.zeros(0, dtype=int) if inliers is None else np.asarray(inliers, dtype=int).ravel()
    return np.asarray(rvec, dtype=np.float64).ravel(), np.asarray(tvec, dtype=np.float64).ravel(), inliers


def _refine(
    object_points: np.ndarray, image_points: np.ndarray, K: np.ndarray, dist: np.ndarray | None,
    rvec: np.ndarray, tvec: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """``cv2.solvePnPRefineLM`` from the RANSAC pose on its inliers; the RANSAC pose if it throws."""
    try:
        rvec, tvec = cv2.solvePnPRefineLM(
            object_points, image_points, K, dist, rvec.reshape(3, 1).copy(), tvec.reshape(3, 1).copy(), REFINE_CRITERIA
        )
    except cv2.error:
        pass  # keep the RANSAC pose; the checks after it still apply
    return np.asarray(rvec, dtype=np.float64).ravel(), np.asarray(tvec, dtype=np.float64).ravel()


def refine_weighted(
    object_points: np.ndarray, image_points: np.ndarray, weights: np.ndarray, K: np.ndarray,
    dist: np.ndarray | None, rvec: np.ndarray, tvec: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Levenberg-Marquardt from (rvec, tvec) minimising sum_i (w_i ||project(X_i) - u_i||)^2 over
    M points: object_points (M, 3) body metres, image_points (M, 2) image px, weights (M,) >= 0
    (heatmap peaks). Equal weights give ``cv2.solvePnPRefineLM``'s answer (same cost up to scale).

    Why: a keypoint's heatmap peak falls as its map spreads, and a spread map's argmax (DARK-refined)
    is further from the truth, so the residuals are weighted by it (measured on 36 evaluations,
    benchmarks/results/evaluation.md). Weights are floored at 1e-3 so that no inlier vanishes from
    the cost. The steps are OpenCV's LM in numpy (its projection Jacobian, a damping that falls
    tenfold on an accepted step and rises tenfold on a rejected one, at most ``REFINE_CRITERIA``'s
    iterations, stopped when a step gains less than ``WEIGHTED_REFINE_TOLERANCE`` of the cost).
    Only steps that lower the cost are taken, so the answer is never worse than the start under
    this cost; a start that is not finite is returned as it is, and so is the last accepted pose
    when OpenCV cannot project or the step's system is singular.
    """
    w = np.repeat(np.maximum(np.asarray(weights, dtype=np.float64), 1e-3), 2)  # rows alternate u, v
    target = np.asarray(image_points, dtype=np.float64).ravel()
    x = np.concatenate([np.ravel(rvec), np.ravel(tvec)]).astype(np.float64)
    if not np.all(np.isfinite(x)):
        return x[:3].copy(), x[3:].copy()

    def weighted(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        projected, d = cv2.projectPoints(object_points, x[:3], x[3:], K, dist)  # d: (2M, 10 + distortion)
        return (projected.ravel() - target) * w, d[:, :6] * w[:, None]  # columns: rvec, then tvec

    try:
        residual, jacobian = weighted(x)
        cost, damping = residual @ residual, 1e-3
        for _ in range(REFINE_CRITERIA[1]):
            normal, gradient = jacobian.T @ jacobian, jacobian.T @ residual
            step = np.linalg.solve(normal + damping * np.diag(np.diag(normal) + 1e-12), -gradient)
            trial = x + step
            trial_residual, trial_jacobian = weighted(trial)
            trial_cost = trial_residual @ trial_residual
            if np.isfinite(trial_cost) and trial_cost <= cost:
                converged = cost - trial_cost <= WEIGHTED_REFINE_TOLERANCE * cost
                x, residual, jacobian, cost, damping = trial, trial_residual, trial_jacobian, trial_cost, damping / 10
                if converged:
                    break
            else:
                damping *= 10
                if damping > 1e12:  # no step lowers the cost: at a minimum to double precision
                    break
    except (cv2.error, np.linalg.LinAlgError):
        pass  # the last accepted pose; the checks after refinement still apply
    return x[:3].copy(), x[3:].copy()


def _spacepose_checks(q: np.ndarray, t: np.ndarray, object_points: np.ndarray, inlier_local: np.ndarray) -> str:
    """Step 5 of the module docstring: "" when the pose passes, else the failure reason."""
    if inlier_local.sum() < MIN_POINTS:
        return FEW_INLIERS
    depths = transform_points(q, t, object_points[inlier_local])[:, 2]
    if t[2] <= 0 or np.any(depths <= 0):
        return BEHIND_CAMERA
    return ""


@dataclass(frozen=True)
class PoseBatch:
    """Poses of F frames: q (F, 4), t (F, 3) (NaN where failed), success (F,), inliers (F, N),
    reasons: F strings ("" on success), reprojection_px (F,)."""

    q: np.ndarray
    t: np.ndarray
    success: np.ndarray
    inliers: np.ndarray
    reasons: list[str]
    reprojection_px: np.ndarray

    def failure_counts(self) -> dict[str, int]:
        """Number of failed frames per reason."""
        return dict(Counter(r for r in self.reasons if r))


def solve_poses(
    keypoints_2d: np.ndarray,
    confidence: np.ndarray,
    keypoints_3d: np.ndarray,
    camera: Camera,
    cfg: EvalConfig,
    seed: int = 0,
    crop_diagonals: np.ndarray | None = None,
) -> PoseBatch:
    """``solve_pose`` over frames: (F, N, 2) image px, (F, N) confidences, 3D keypoints (N, 3) for
    every frame or (F, N, 3) one set per frame (a fleet's sequences), and optionally (F,) crop
    diagonals in image px -> PoseBatch."""
    keypoints_2d = np.asarray(keypoints_2d, dtype=np.float64)
    confidence = np.asarray(confidence, dtype=np.float64)
    if keypoints_2d.ndim != 3 or confidence.shape != keypoints_2d.shape[:2]:
        raise ValueError(f"solve_poses expects (F, N, 2) and (F, N); got {keypoints_2d.shape}, {confidence.shape}")
    frames = len(keypoints_2d)
    diagonals = [None] * frames if crop_diagonals is None else np.asarray(crop_diagonals, dtype=np.float64).ravel()
    if len(diagonals) != frames:
        raise ValueError(f"solve_poses got {len(diagonals)} crop diagonals for {frames} frames")
    points = np.asarray(keypoints_3d, dtype=np.float64)
    per_frame = points if points.ndim == 3 else [points] * frames
    if len(per_frame) != frames:
        raise ValueError(f"solve_poses got {len(per_frame)} 3D keypoint sets for {frames} frames")
    estimates = [
        solve_pose(k, c, p, camera, cfg, seed, d) for k, c, p, d in zip(keypoints_2d, confidence, per_frame, diagonals)
    ]
    return stack_estimates(estimates, keypoints_2d.shape[1])


def stack_estimates(estimates: list[PoseEstimate], num_keypoints: int) -> PoseBatch:
    """Stack per-frame estimates into a PoseBatch (an empty list gives F = 0)."""
    return PoseBatch(
        q=np.array([e.q for e in estimates]).reshape(-1, 4),
        t=np.array([e.t for e in estimates]).reshape(-1, 3),
        success=np.array([e.success for e in estimates], dtype=bool),
        inliers=np.array([e.inliers for e in estimates], dtype=bool).reshape(-1, num_keypoints),
        reasons=[e.reason for e in estimates],
        reprojection_px=np.array([e.reprojection_px for e in estimates], dtype=np.float64),
    )
