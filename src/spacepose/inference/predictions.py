"""``Predictions``: what inference gives for the frames of a split, and how shards join."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from spacepose import metrics
from spacepose.data.records import Dataset
from spacepose.pose import PoseBatch


@dataclass
class Predictions:
    """Per-frame results of one split (F frames, N keypoints), in sequence then frame order.

    sequence, filename: (F,) str; frame_number: (F,) Frame.index; sequence_index, frame_index:
    (F,) positions in ``dataset.split(split)`` and in its frames; keypoints: (F, N, 2) predicted,
    image px; confidence: (F, N) heatmap peaks; gt_keypoints: (F, N, 2) image px (NaN where
    unlabelled); visibility: (F, N) labelled keypoints; q_gt (F, 4), t_gt (F, 3): ground truth
    (NaN where unlabelled); poses: PnP results (None when poses were not solved); boxes: (F, 4)
    crop boxes used, image px; view_spread_deg: (F,) the largest angle between a test-time view's
    own pose and the pose of the averaged maps (180 where a PnP fails; ``eval.view_spread``, else None).
    """

    sequence: np.ndarray
    filename: np.ndarray
    frame_number: np.ndarray
    sequence_index: np.ndarray
    frame_index: np.ndarray
    keypoints: np.ndarray
    confidence: np.ndarray
    gt_keypoints: np.ndarray
    visibility: np.ndarray
    q_gt: np.ndarray
    t_gt: np.ndarray
    poses: PoseBatch | None = None
    boxes: np.ndarray | None = None
    image_paths: list[Path] = field(default_factory=list)
    view_spread_deg: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.keypoints.shape[0])

    @property
    def labelled(self) -> np.ndarray:
        """(F,) frames with a ground-truth pose."""
        return np.all(np.isfinite(self.q_gt), axis=1) & np.all(np.isfinite(self.t_gt), axis=1)

    def frame_metrics(self) -> metrics.FrameMetrics:
        """``metrics.frame_metrics`` of every frame, labelled or not; without solved poses
        (``poses is None``) every pose counts as failed."""
        frames = len(self)
        if self.poses is None:
            q_pred, t_pred, success = np.full((frames, 4), np.nan), np.full((frames, 3), np.nan), np.zeros(frames, bool)
        else:
            q_pred, t_pred, success = self.poses.q, self.poses.t, self.poses.success
        return metrics.frame_metrics(
            self.keypoints, self.gt_keypoints, self.visibility, q_pred, t_pred,
            self.q_gt, self.t_gt, success, self.sequence,
        )


OPTIONAL_FIELDS = ("poses", "boxes", "image_paths", "view_spread_deg")  # None, or not an array, in some Predictions


def concatenate_predictions(parts: list[Predictions]) -> Predictions:
    """One ``Predictions`` from shards of a split (e.g. one per distributed rank), in sequence then
    frame order whatever order the shards came in: the frames a single process would have listed."""
    parts = [p for p in parts if len(p)] or parts[:1]
    arrays = {f.name: np.concatenate([getattr(p, f.name) for p in parts])
              for f in dataclasses.fields(Predictions) if f.name not in OPTIONAL_FIELDS}
    order = np.lexsort((arrays["frame_index"], arrays["sequence_index"]))
    arrays = {k: v[order] for k, v in arrays.items()}
    boxes, spread = (np.concatenate([getattr(p, name) for p in parts])[order]
                     if all(getattr(p, name) is not None for p in parts) else None
                     for name in ("boxes", "view_spread_deg"))
    poses = None
    if all(p.poses is not None for p in parts):
        reasons = [r for p in parts for r in p.poses.reasons]
        poses = PoseBatch(
            **{name: np.concatenate([getattr(p.poses, name) for p in parts])[order]
               for name in ("q", "t", "success", "inliers", "reprojection_px")},
            reasons=[reasons[i] for i in order],
        )
    paths = [path for p in parts for path in p.image_paths]
    image_paths = [paths[i] for i in order] if len(paths) == len(order) else paths
    return Predictions(**arrays, poses=poses, boxes=boxes, image_paths=image_paths, view_spread_deg=spread)


def box_diagonals(boxes: np.ndarray) -> np.ndarray:
    """(F, 4) boxes (xmin, ymin, xmax, ymax) -> (F,) diagonals, same unit."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    return np.hypot(boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1])


def frame_fields(dataset: Dataset, split: str, sequence_index: np.ndarray, frame_index: np.ndarray) -> dict[str, Any]:
    """The ``Predictions`` fields that name frames: sequence, filename, frame number, image path."""
    sequences = dataset.split(split)
    frames = [sequences[s].frames[f] for s, f in zip(sequence_index, frame_index)]
    return {
        "sequence": np.array([f.sequence for f in frames], dtype=object),
        "filename": np.array([f.filename for f in frames], dtype=object),
        "frame_number": np.array([f.index for f in frames], dtype=np.int64),
        "image_paths": [f.image_path for f in frames],
    }
