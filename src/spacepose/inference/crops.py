"""Where a frame is cropped when no box is annotated: the boxes file, the previous pose, or a
detection on the whole image; and the geometry of crop boxes.

Boxes are (xmin, ymin, xmax, ymax) in image px; a crop of side ``margin`` x the box's larger side
is centred on a box (``spacepose.data.crop``).
"""

from __future__ import annotations

import numpy as np

from spacepose.data.crop import crop_to_image
from spacepose.data.records import Camera, Dataset, Frame
from spacepose.geometry import bounding_box, project_points
from spacepose.pose import PoseEstimate

DETECTION_ENLARGE = 1.25  # the detected keypoints' box is enlarged by this before the second pass


def at_least(box: np.ndarray, side: float) -> np.ndarray:
    """``box`` grown about its centre to sides of at least ``side`` image px."""
    centre, half = (box[:2] + box[2:]) / 2, np.maximum((box[2:] - box[:2]) / 2, side / 2)
    return np.concatenate([centre - half, centre + half])


def min_box_side(input_size: tuple[int, int]) -> float:
    """The smallest box (image px) a crop is cut around when no label gives it: half the network's
    input side. A smaller crop is upsampled more than 2x and shows the network no more than a blob,
    on which it can be confident and wrong (measured on the demo's long sequences)."""
    return min(input_size) / 2.0


def crop_box(affine: np.ndarray, input_size: tuple[int, int]) -> np.ndarray:
    """The image-px region (xmin, ymin, xmax, ymax) a crop of ``input_size`` (H, W) covers, from its
    (2, 3) image -> crop affine."""
    h, w = input_size
    corners = crop_to_image(np.array([[-0.5, -0.5], [w - 0.5, h - 0.5]]), affine)
    return np.concatenate([corners.min(axis=0), corners.max(axis=0)])


def batch_to_image(points_crop: np.ndarray, affines: np.ndarray) -> np.ndarray:
    """(B, N, 2) crop px with (B, 2, 3) image -> crop affines -> (B, N, 2) image px."""
    return np.stack([crop_to_image(p, a) for p, a in zip(points_crop, affines)])


def detection_box(camera: Camera, margin: float) -> np.ndarray:
    """A box whose crop (side = margin * its larger side) is the whole image, letterboxed."""
    cx, cy = (camera.width - 1) / 2.0, (camera.height - 1) / 2.0
    half_w, half_h = camera.width / (2.0 * margin), camera.height / (2.0 * margin)
    return np.array([cx - half_w, cy - half_h, cx + half_w, cy + half_h])


def keypoint_box(keypoints: np.ndarray, confidence: np.ndarray, min_confidence: float, enlarge: float = 1.0) -> np.ndarray | None:
    """Box of the confident keypoints (at least the 4 most confident), enlarged about its centre;
    None when fewer than two keypoints are finite."""
    finite = np.all(np.isfinite(keypoints), axis=1)
    keep = finite & (confidence >= min_confidence)
    if keep.sum() < 4:
        order = np.argsort(-np.where(finite, confidence, -np.inf), kind="stable")[:4]
        keep = np.zeros_like(finite)
        keep[order] = True
        keep &= finite
    if keep.sum() < 2:
        return None
    box = bounding_box(keypoints, keep)
    centre = (box[:2] + box[2:]) / 2.0
    half = np.maximum((box[2:] - box[:2]) / 2.0 * enlarge, 2.0)  # never an empty box
    return np.concatenate([centre - half, centre + half])


def pose_box(q: np.ndarray, t: np.ndarray, keypoints_3d: np.ndarray, camera: Camera) -> np.ndarray:
    """Box of the 3D keypoints projected with an estimated pose (image px)."""
    return bounding_box(project_points(q, t, keypoints_3d, camera.K, camera.dist))


def plausible_box(box: np.ndarray, camera: Camera) -> bool:
    """A finite box that overlaps the image and is not absurdly large (a wild pose's projection)."""
    if not np.all(np.isfinite(box)):
        return False
    overlaps = box[2] > 0 and box[3] > 0 and box[0] < camera.width - 1 and box[1] < camera.height - 1
    return bool(overlaps and max(box[2] - box[0], box[3] - box[1]) < 2 * max(camera.width, camera.height))


class CropTracker:
    """Where to crop each sequence's next frame: the boxes file, else the box of the previous
    frame's estimated pose, else a detection on the whole image.

    The crop source of ``predict_tracked``: ``box(sequence_index, frame)`` before a frame is read,
    ``given(frame)`` whether that box came from the boxes file, ``update(sequence_index, frame,
    estimate, keypoints, confidence)`` once it is posed.
    """

    def __init__(self, dataset: Dataset, margin: float, boxes: dict[str, np.ndarray] | None = None):
        self.camera = dataset.camera
        self.keypoints_3d = dataset.keypoints_3d
        self.boxes = boxes or {}
        self.full_image_box = detection_box(dataset.camera, margin)
        self.last_pose: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def box(self, sequence_index: int, frame: Frame) -> tuple[np.ndarray, bool]:
        """(crop box, whether it is the whole-image detection box) for a sequence's next frame."""
        if frame.filename in self.boxes:
            return np.asarray(self.boxes[frame.filename], dtype=np.float64), False
        if sequence_index in self.last_pose:
            return self.pose_box_or_detection(*self.last_pose[sequence_index])
        return self.full_image_box.copy(), True

    def given(self, frame: Frame) -> bool:
        """Whether the boxes file gives this frame's box (a box the user chose: never rescaled)."""
        return frame.filename in self.boxes

    def pose_box_or_detection(self, q: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, bool]:
        """The box of the keypoints under a pose, or the whole image when that box is implausible."""
        box = pose_box(q, t, self.keypoints_3d, self.camera)
        if plausible_box(box, self.camera):
            return box, False
        return self.full_image_box.copy(), True

    def update(self, sequence_index: int, frame: Frame, estimate: PoseEstimate, keypoints: np.ndarray,
               confidence: np.ndarray) -> None:
        """Remember a frame's pose; a failure makes the next frame re-detect."""
        if estimate.success:
            self.last_pose[sequence_index] = (estimate.q, estimate.t)
        else:
            self.last_pose.pop(sequence_index, None)
