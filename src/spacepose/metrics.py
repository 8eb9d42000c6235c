"""Keypoint and pose metrics of the paper, vectorised over frames; aggregation kept separate.

Per-frame functions take arrays over F frames and return per-frame values. Frames whose pose
estimate failed carry NaN poses; their pose errors are NaN and the plain aggregates skip them
(``e_t``, ``e_q_deg``, ... are over the frames with a pose), with the failure count and rate
beside. The strict aggregates (``*_all``) count every labelled frame, a failure at the worst
values ``FAILURE_E_Q_DEG`` (180 deg) and ``E_t = ||t||`` (the estimate at the camera centre), so
``E_P = pi + 1``: a model that fails on its hard frames does not look better than one that
answers them badly.

Definitions (the paper, section 4.2; SPNv2 ``core/utils/metrics.py`` for the SPEED+ score):

- ``E_t = ||t_hat - t||`` (metres).
- ``E_q = 2 arccos(min(|<q_hat, q>|, 1))`` on normalised quaternions, so ``q`` and ``-q`` agree
  (radians and degrees; the paper's tables use degrees and call it E_R in Table 2).
- ``E_P = E_q[rad] + E_t / ||t||``.
- SPEED+ score: per frame ``speed_t + speed_q`` with ``speed_t = E_t / ||t||`` and
  ``speed_q = E_q[rad]``; with thresholds (the lab's ground-truth precision) ``speed_q = 0`` when
  ``E_q < 0.169 deg`` and ``speed_t = 0`` when ``speed_t < 2.173e-3``. Without thresholds the score
  is E_P. The dataset score is the mean over frames.
- PCK@k (k in percent): a labelled keypoint is correct when its pixel error is below k % of the
  diagonal of a keypoint bounding box. Two normalisations: ``"pred"`` (the box of the predicted
  keypoints, as the paper states) and ``"gt"`` (the box of the ground-truth keypoints, the common
  practice). Both boxes enclose the same keypoints: the labelled (visible) ones of that frame.
  Per frame, PCK is the fraction of that frame's labelled keypoints that are correct; the dataset
  value is pooled over all labelled keypoints (``pck{k}_{norm}``), and the mean of the per-frame
  values is given beside (``pck{k}_{norm}_frame_mean``). Values are in percent.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

PCK_THRESHOLDS: tuple[float, ...] = (1.0, 5.0, 10.0)
NORMALISATIONS: tuple[str, ...] = ("pred", "gt")
SPEED_Q_THRESHOLD_DEG = 0.169
SPEED_T_THRESHOLD = 2.173e-3
# The paper's Table 3: subsets of frames whose per-frame PCK@10 exceeds these percentages.
FILTER_THRESHOLDS: tuple[float, ...] = (12.5, 25.0, 50.0, 90.0)
# Distance bins by the ground-truth range ||t||: close < 5 m <= mid < 8 m <= far. SPADES spans
# 3.5 to 12 m, so these split it roughly in thirds.
DISTANCE_EDGES: tuple[float, ...] = (5.0, 8.0)
# A failed PnP counts in the strict means (``*_all``) as the worst attitude and a translation
# estimate at the camera centre (E_t = ||t||, E_t / ||t|| = 1).
FAILURE_E_Q_DEG = 180.0


def _as_float(x: np.ndarray) -> np.ndarray:
    return np.asarray(x, dtype=np.float64)


def _check_last(name: str, array: np.ndarray, size: int) -> None:
    if array.ndim < 1 or array.shape[-1] != size:
        raise ValueError(f"{name}: expected shape (..., {size}), got {array.shape}")


def translation_error(t_pred: np.ndarray, t_gt: np.ndarray) -> np.ndarray:
    """E_t: (F, 3), (F, 3) metres -> (F,) metres. NaN where the prediction is NaN."""
    t_pred, t_gt = _as_float(t_pred), _as_float(t_gt)
    _check_last("t_pred", t_pred, 3)
    _check_last("t_gt", t_gt, 3)
    return np.linalg.norm(t_pred - t_gt, axis=-1)


def rotation_error(q_pred: np.ndarray, q_gt: np.ndarray) -> np.ndarray:
    """E_q in radians: (F, 4), (F, 4) xyzw (any norm) -> (F,) in [0, pi]; invariant to q = -q.

    NaN where either quaternion is NaN or zero (a failed estimate), never an exception.
    """
    q_pred, q_gt = _as_float(q_pred), _as_float(q_gt)
    _check_last("q_pred", q_pred, 4)
    _check_last("q_gt", q_gt, 4)
    with np.errstate(invalid="ignore", divide="ignore"):
        q_pred = q_pred / np.linalg.norm(q_pred, axis=-1, keepdims=True)
        q_gt = q_gt / np.linalg.norm(q_gt, axis=-1, keepdims=True)
        dot = np.abs(np.sum(q_pred * q_gt, axis=-1))
    # min(|<.,.>|, 1) guards arccos against round-off above 1; NaN stays NaN.
    return 2.0 * np.arccos(np.where(dot > 1.0, 1.0, dot))


@dataclass(frozen=True)
class PoseErrors:
    """Per-frame pose errors, each (F,) float64, NaN for frames without an estimate.

    e_t: metres; e_t_rel: E_t / ||t||; e_q_rad, e_q_deg: orientation error; e_pose: E_P;
    speed, speed_thresholded: per-frame SPEED+ score without and with the precision thresholds.
    """

    e_t: np.ndarray
    e_t_rel: np.ndarray
    e_q_rad: np.ndarray
    e_q_deg: np.ndarray
    e_pose: np.ndarray
    speed: np.ndarray
    speed_thresholded: np.ndarray


def speed_score(e_t_rel: np.ndarray, e_q_rad: np.ndarray, thresholds: bool = True) -> np.ndarray:
    """Per-frame SPEED+ score speed_t + speed_q (SPNv2); the thresholds zero errors below precision."""
    speed_t = _as_float(e_t_rel).copy()
    speed_q = _as_float(e_q_rad).copy()
    if thresholds:
        speed_t[speed_t < SPEED_T_THRESHOLD] = 0.0
        speed_q[np.rad2deg(speed_q) < SPEED_Q_THRESHOLD_DEG] = 0.0
    return speed_t + speed_q


def pose_errors(q_pred: np.ndarray, t_pred: np.ndarray, q_gt: np.ndarray, t_gt: np.ndarray) -> PoseErrors:
    """All per-frame pose errors of (F, 4), (F, 3) estimates against (F, 4), (F, 3) ground truth."""
    e_t = translation_error(t_pred, t_gt)
    with np.errstate(invalid="ignore", divide="ignore"):
        e_t_rel = e_t / np.linalg.norm(_as_float(t_gt), axis=-1)
    e_q = rotation_error(q_pred, q_gt)
    return PoseErrors(
        e_t=e_t,
        e_t_rel=e_t_rel,
        e_q_rad=e_q,
        e_q_deg=np.rad2deg(e_q),
        e_pose=e_q + e_t_rel,
        speed=speed_score(e_t_rel, e_q, thresholds=False),
        speed_thresholded=speed_score(e_t_rel, e_q, thresholds=True),
    )


def keypoint_box_diagonal(keypoints: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """(F, N, 2) px and (F, N) bool -> (F,) diagonal of the box of the masked keypoints (NaN if none)."""
    keypoints = _as_float(keypoints)
    sel = np.asarray(mask, dtype=bool)[..., None] & np.isfinite(keypoints)
    lo = np.where(sel, keypoints, np.inf).min(axis=-2)
    hi = np.where(sel, keypoints, -np.inf).max(axis=-2)
    with np.errstate(invalid="ignore"):
        diag = np.hypot(hi[..., 0] - lo[..., 0], hi[..., 1] - lo[..., 1])
    return np.where(np.isfinite(diag), diag, np.nan)


def pck_correct(
    pred: np.ndarray,
    gt: np.ndarray,
    visible: np.ndarray,
    thresholds: tuple[float, ...] = PCK_THRESHOLDS,
    normalisation: str = "pred",
) -> np.ndarray:
    """Which keypoints are correct: (F, N, 2) predicted px, (F, N, 2) ground truth px, (F, N) bool
    labelled -> (F, N, T) bool for thresholds T (percent of the box diagonal).

    Unlabelled keypoints are never correct (callers count only ``visible``); a non-finite prediction
    of a labelled keypoint counts as wrong.
    """
    if normalisation not in NORMALISATIONS:
        raise ValueError(f"normalisation must be one of {NORMALISATIONS}, got {normalisation!r}")
    pred, gt = _as_float(pred), _as_float(gt)
    visible = np.asarray(visible, dtype=bool) & np.all(np.isfinite(gt), axis=-1)
    if pred.shape != gt.shape or pred.shape[:-1] != visible.shape or pred.shape[-1] != 2:
        raise ValueError(f"expected pred, gt (F, N, 2) and visible (F, N); got {pred.shape}, {gt.shape}, {visible.shape}")
    box_points = pred if normalisation == "pred" else gt
    diag = keypoint_box_diagonal(box_points, visible)  # (F,)
    error = np.linalg.norm(pred - gt, axis=-1)  # (F, N)
    limits = diag[:, None, None] * (np.asarray(thresholds, dtype=np.float64) / 100.0)  # (F, 1, T)
    with np.errstate(invalid="ignore"):
        correct = error[..., None] < limits
    return correct & visible[..., None]


@dataclass
class FrameMetrics:
    """Per-frame metrics of one evaluation (F frames, N keypoints, T PCK thresholds).

    sequence: (F,) names; distance: (F,) ground-truth ||t|| metres; success: (F,) the PnP solved;
    has_pose: (F,) ground-truth pose present; visible: (F, N) labelled keypoints;
    correct[norm]: (F, N, T) bool; pck[norm]: (F, T) percent (NaN without labelled keypoints);
    errors: PoseErrors (NaN for failed or unlabelled frames); thresholds: T values in percent.
    """

    sequence: np.ndarray
    distance: np.ndarray
    success: np.ndarray
    has_pose: np.ndarray
    visible: np.ndarray
    correct: dict[str, np.ndarray]
    pck: dict[str, np.ndarray]
    errors: PoseErrors
    thresholds: tuple[float, ...] = PCK_THRESHOLDS
    extra: dict[str, np.ndarray] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.sequence.shape[0])

    def subset(self, mask: np.ndarray) -> "FrameMetrics":
        """The frames where ``mask`` (F,) bool is True."""
        mask = np.asarray(mask, dtype=bool)
        errs = PoseErrors(**{k: v[mask] for k, v in vars(self.errors).items()})
        return FrameMetrics(
            sequence=self.sequence[mask],
            distance=self.distance[mask],
            success=self.success[mask],
            has_pose=self.has_pose[mask],
            visible=self.visible[mask],
            correct={k: v[mask] for k, v in self.correct.items()},
            pck={k: v[mask] for k, v in self.pck.items()},
            errors=errs,
            thresholds=self.thresholds,
            extra={k: v[mask] for k, v in self.extra.items()},
        )


def frame_metrics(
    pred_keypoints: np.ndarray,
    gt_keypoints: np.ndarray,
    visible: np.ndarray,
    q_pred: np.ndarray,
    t_pred: np.ndarray,
    q_gt: np.ndarray,
    t_gt: np.ndarray,
    success: np.ndarray,
    sequence: np.ndarray | list[str],
    thresholds: tuple[float, ...] = PCK_THRESHOLDS,
) -> FrameMetrics:
    """Every per-frame metric of an evaluation.

    pred_keypoints, gt_keypoints: (F, N, 2) image px (gt NaN where unlabelled); visible: (F, N);
    q_pred (F, 4), t_pred (F, 3): estimates (NaN where PnP failed); q_gt, t_gt: ground truth (NaN
    where unlabelled); success: (F,) bool; sequence: (F,) sequence names.
    """
    success = np.asarray(success, dtype=bool)
    q_pred = np.where(success[:, None], _as_float(q_pred), np.nan)
    t_pred = np.where(success[:, None], _as_float(t_pred), np.nan)
    q_gt, t_gt = _as_float(q_gt), _as_float(t_gt)
    has_pose = np.all(np.isfinite(q_gt), axis=1) & np.all(np.isfinite(t_gt), axis=1)
    visible = np.asarray(visible, dtype=bool) & np.all(np.isfinite(_as_float(gt_keypoints)), axis=-1)
    correct, pck = {}, {}
    counts = visible.sum(axis=1)
    for norm in NORMALISATIONS:
        correct[norm] = pck_correct(pred_keypoints, gt_keypoints, visible, thresholds, norm)
        with np.errstate(invalid="ignore", divide="ignore"):
            pck[norm] = np.where(counts[:, None] > 0, 100.0 * correct[norm].sum(axis=1) / counts[:, None], np.nan)
    return FrameMetrics(
        sequence=np.asarray(sequence, dtype=object),
        distance=np.linalg.norm(t_gt, axis=1),
        success=success,
        has_pose=has_pose,
        visible=visible,
        correct=correct,
        pck=pck,
        errors=pose_errors(q_pred, t_pred, q_gt, t_gt),
        thresholds=tuple(float(k) for k in thresholds),
    )


def _mean(values: np.ndarray) -> float:
    """Mean over finite values; NaN (not a warning) when there are none."""
    values = values[np.isfinite(values)]
    return float(values.mean()) if values.size else float("nan")


def _median(values: np.ndarray) -> float:
    values = values[np.isfinite(values)]
    return float(np.median(values)) if values.size else float("nan")


def threshold_key(k: float) -> str:
    """1.0 -> "1", 12.5 -> "12.5": the compact spelling used in metric names."""
    return f"{k:g}"


def summarize(fm: FrameMetrics) -> dict[str, float | int]:
    """Aggregate per-frame metrics into one dict (PCK in percent, errors averaged over posed frames).

    Keys: frames, labelled_frames, pose_failures, failure_rate (of all frames), posed_frames,
    pck{k}_{pred|gt} (pooled), pck{k}_{pred|gt}_frame_mean, e_t, e_t_median, e_t_rel, e_q_deg,
    e_q_deg_median, e_q_rad, e_pose, speed_score, speed_score_thresholded.
    """
    frames = len(fm)
    failures = int((~fm.success).sum())
    out: dict[str, float | int] = {
        "frames": frames,
        "labelled_frames": int(fm.has_pose.sum()),
        "pose_failures": failures,
        "failure_rate": failures / frames if frames else float("nan"),
    }
    labelled_keypoints = int(fm.visible.sum())
    for norm in NORMALISATIONS:
        for j, k in enumerate(fm.thresholds):
            key = f"pck{threshold_key(k)}_{norm}"
            hits = int(fm.correct[norm][..., j].sum())
            out[key] = 100.0 * hits / labelled_keypoints if labelled_keypoints else float("nan")
            out[f"{key}_frame_mean"] = _mean(fm.pck[norm][:, j])
    e = fm.errors
    out["posed_frames"] = int(np.isfinite(e.e_pose).sum())
    out["e_t"] = _mean(e.e_t)
    out["e_t_median"] = _median(e.e_t)
    out["e_t_rel"] = _mean(e.e_t_rel)
    out["e_q_deg"] = _mean(e.e_q_deg)
    out["e_q_deg_median"] = _median(e.e_q_deg)
    out["e_q_rad"] = _mean(e.e_q_rad)
    out["e_pose"] = _mean(e.e_pose)
    out["speed_score"] = _mean(e.speed)
    out["speed_score_thresholded"] = _mean(e.speed_thresholded)
    out.update(strict_pose_means(fm))
    return out


def strict_pose_means(fm: FrameMetrics) -> dict[str, float]:
    """Pose errors over every labelled frame, PnP failures at the worst values (module docstring):
    e_t_all, e_q_deg_all, e_q_deg_median_all, e_pose_all."""
    e = fm.errors
    failed = fm.has_pose & ~fm.success
    labelled = fm.has_pose
    e_t = np.where(failed, fm.distance, e.e_t)[labelled]
    e_q = np.where(failed, FAILURE_E_Q_DEG, e.e_q_deg)[labelled]
    e_pose = np.where(failed, np.pi + 1.0, e.e_pose)[labelled]
    return {"e_t_all": _mean(e_t), "e_q_deg_all": _mean(e_q), "e_q_deg_median_all": _median(e_q),
            "e_pose_all": _mean(e_pose)}


def per_sequence(fm: FrameMetrics) -> list[tuple[str, dict[str, float | int]]]:
    """``summarize`` for each sequence, in order of first appearance."""
    names = list(dict.fromkeys(fm.sequence.tolist()))
    return [(name, summarize(fm.subset(fm.sequence == name))) for name in names]


def pck_filtering(
    fm: FrameMetrics,
    thresholds: tuple[float, ...] = FILTER_THRESHOLDS,
    normalisation: str = "pred",
    pck_threshold: float = 10.0,
) -> list[dict[str, float | int | str]]:
    """The paper's Table 3: metrics on subsets of frames with per-frame PCK@10 > each threshold.

    Only frames with labelled keypoints take part. Each row: setup ("No filtering" or "PCK>x"),
    frames, data_pct (share of frames kept, percent), pck10 (pooled over the kept frames, in the
    given normalisation), e_t, e_q_deg, e_pose (means over kept frames with a pose).
    """
    if pck_threshold not in fm.thresholds:
        raise ValueError(f"PCK@{pck_threshold:g} was not computed; thresholds are {fm.thresholds}")
    j = fm.thresholds.index(pck_threshold)
    labelled = fm.visible.any(axis=1)
    base = fm.subset(labelled)
    per_frame = base.pck[normalisation][:, j]
    rows = []
    for threshold in (None, *thresholds):
        keep = np.ones(len(base), bool) if threshold is None else per_frame > threshold
        part = summarize(base.subset(keep))
        rows.append(
            {
                "setup": "No filtering" if threshold is None else f"PCK>{threshold_key(threshold)}",
                "frames": int(keep.sum()),
                "data_pct": 100.0 * keep.sum() / len(base) if len(base) else float("nan"),
                "pck10": part[f"pck{threshold_key(pck_threshold)}_{normalisation}"],
                "e_t": part["e_t"],
                "e_q_deg": part["e_q_deg"],
                "e_pose": part["e_pose"],
            }
        )
    return rows


def distance_bins(edges: tuple[float, ...] = DISTANCE_EDGES) -> list[tuple[str, float, float]]:
    """Named [low, high) range bins from increasing edges: 2 edges give close / mid / far."""
    edges = tuple(float(e) for e in edges)
    if any(b <= a for a, b in zip(edges, edges[1:])) or any(e <= 0 for e in edges):
        raise ValueError(f"distance edges must be positive and increasing, got {edges}")
    bounds = (0.0, *edges, float("inf"))
    names = ["close", "mid", "far"] if len(edges) == 2 else [f"bin{i}" for i in range(len(bounds) - 1)]
    return [(names[i], bounds[i], bounds[i + 1]) for i in range(len(bounds) - 1)]


def by_distance(fm: FrameMetrics, edges: tuple[float, ...] = DISTANCE_EDGES) -> list[dict[str, float | int | str]]:
    """Errors against the ground-truth range ||t||, one row per bin [low, high) metres.

    Each row: bin, range_m ("5-8"), frames, data_pct, pck10_pred, pck10_gt, e_t, e_t_rel, e_q_deg,
    e_pose, failure_rate. Frames without a ground-truth pose are left out.
    """
    posed = fm.subset(fm.has_pose)
    rows = []
    for name, low, high in distance_bins(edges):
        keep = (posed.distance >= low) & (posed.distance < high)
        part = summarize(posed.subset(keep))
        rows.append(
            {
                "bin": name,
                "range_m": f"{low:g}-{high:g}" if np.isfinite(high) else f">={low:g}",
                "frames": int(keep.sum()),
                "data_pct": 100.0 * keep.sum() / len(posed) if len(posed) else float("nan"),
                "pck10_pred": part.get("pck10_pred", float("nan")),
                "pck10_gt": part.get("pck10_gt", float("nan")),
                "e_t": part["e_t"],
                "e_t_rel": part["e_t_rel"],
                "e_q_deg": part["e_q_deg"],
                "e_pose": part["e_pose"],
                "failure_rate": part["failure_rate"],
            }
        )
    return rows


# ----------------------------------------------------------------------------------------------
# Tracks


def jitter_deg(q_pred: np.ndarray, q_gt: np.ndarray, sequence: np.ndarray) -> float:
    """RMS, degrees, over consecutive frames of one sequence (both posed), of the angle between the
    estimated frame-to-frame rotation R_{k+1} R_k^T and the true one: how much an estimate shakes
    about the truth's own motion. q (F, 4) xyzw in frame order; NaN rows are skipped."""
    from spacepose.geometry import quat_conjugate, quat_multiply

    q_pred, q_gt = _as_float(q_pred), _as_float(q_gt)
    sequence = np.asarray(sequence)
    same = sequence[1:] == sequence[:-1]
    valid = np.all(np.isfinite(q_pred), axis=1) & np.all(np.isfinite(q_gt), axis=1)
    pairs = same & valid[1:] & valid[:-1]
    if not pairs.any():
        return float("nan")
    step_pred = quat_multiply(q_pred[1:][pairs], quat_conjugate(q_pred[:-1][pairs]))
    step_gt = quat_multiply(q_gt[1:][pairs], quat_conjugate(q_gt[:-1][pairs]))
    angles = np.degrees(rotation_error(step_pred, step_gt))
    return float(np.sqrt(np.mean(angles**2)))


def track_summary(q_pred: np.ndarray, t_pred: np.ndarray, q_gt: np.ndarray, t_gt: np.ndarray,
                  sequence: np.ndarray, far_deg: float = 90.0) -> dict[str, float]:
    """The figures that compare a track with per-frame poses over labelled frames in frame order:
    E_t mean, E_q mean and median (deg), E_P mean, the share (%) of frames more than ``far_deg`` off,
    jitter (``jitter_deg``), and the share (%) of frames without a pose (counted as off)."""
    errors = pose_errors(q_pred, t_pred, q_gt, t_gt)
    posed = np.isfinite(errors.e_q_deg)
    far = (~posed) | (np.nan_to_num(errors.e_q_deg, nan=180.0) > far_deg)
    return {
        "frames": int(len(posed)),
        "e_t": _mean(errors.e_t[posed]),
        "e_q_deg": _mean(errors.e_q_deg[posed]),
        "e_q_deg_median": _median(errors.e_q_deg[posed]),
        "e_pose": _mean(errors.e_pose[posed]),
        "far_pct": 100.0 * float(far.mean()) if len(far) else float("nan"),
        "jitter_deg": jitter_deg(q_pred, q_gt, sequence),
        "unposed_pct": 100.0 * float((~posed).mean()) if len(posed) else float("nan"),
    }
