"""Where a frame is cropped when no box is annotated (crop sources: the boxes file, the previous
pose; the pose track's prediction is ``inference.track``'s), and the geometry of crop boxes.

Boxes are (xmin, ymin, xmax, ymax) in image px; a crop of side ``margin`` x the box's larger side
is centred on a box (``spacepose.data.crop``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal, Protocol

import numpy as np

from spacepose.data.crop import crop_to_image
from spacepose.data.records import Camera, Dataset, Frame
from spacepose.geometry import bounding_box, project_points
from spacepose.pose import PoseEstimate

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


# ----------------------------------------------------------------------------------------------
# Crop sources: where a frame is cropped, from what came before it


@dataclass(frozen=True)
class CropChoice:
    """A frame's crop box (image px) and where it came from: "boxes file" (the user's: used as it
    is), "previous pose" or "track" (from the earlier frames: an unsure crop is tried at other scales)."""

    box: np.ndarray
    source: Literal["boxes file", "previous pose", "track"]

    @property
    def rescalable(self) -> bool:
        return self.source != "boxes file"


class CropSource(Protocol):
    """Where to crop each sequence's next frame, and what it learns from the frame's pose.

    ``box`` is asked before a frame is read and answers None when nothing places the frame (the
    sequence's first frame, a lost track): the frame is then searched for
    (``spacepose.inference.search``). ``update`` is told of every frame's pose in time order and
    returns what it made of it for that frame (a tracked pose, or None)."""

    def box(self, sequence_index: int, frame: Frame) -> CropChoice | None: ...

    def update(self, sequence_index: int, frame: Frame, estimate: PoseEstimate, keypoints: np.ndarray,
               confidence: np.ndarray) -> Any: ...


class PreviousPoseCrops:
    """The box of the 3D keypoints projected with the sequence's previous frame's PnP pose; nothing
    after a failed or implausible pose."""

    def __init__(self, dataset: Dataset):
        self.camera = dataset.camera
        self.keypoints_3d = dataset.keypoints_3d
        self.own_points = dataset.own_points()  # a fleet's sequences have their own
        self.last_pose: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def box(self, sequence_index: int, frame: Frame) -> CropChoice | None:
        if sequence_index not in self.last_pose:
            return None
        points = self.own_points.get(frame.sequence, self.keypoints_3d)
        box = pose_box(*self.last_pose[sequence_index], points, self.camera)
        return CropChoice(box, "previous pose") if plausible_box(box, self.camera) else None

    def update(self, sequence_index: int, frame: Frame, estimate: PoseEstimate, keypoints: np.ndarray,
               confidence: np.ndarray) -> None:
        if estimate.success:
            self.last_pose[sequence_index] = (estimate.q, estimate.t)
        else:
            self.last_pose.pop(sequence_index, None)


class BoxesFileCrops:
    """The boxes file's box where it has the frame (``boxes``: {(sequence, filename): (4,) box};
    sequence "" for a file without a sequence column), else ``inner``'s choice; every pose goes on
    to ``inner``."""

    def __init__(self, boxes: dict[tuple[str, str], np.ndarray], inner: CropSource):
        self.boxes = boxes
        self.inner = inner

    def given(self, frame: Frame) -> np.ndarray | None:
        box = self.boxes.get((frame.sequence, frame.filename))
        return self.boxes.get(("", frame.filename)) if box is None else box

    def box(self, sequence_index: int, frame: Frame) -> CropChoice | None:
        given = self.given(frame)
        if given is not None:
            return CropChoice(np.asarray(given, dtype=np.float64), "boxes file")
        return self.inner.box(sequence_index, frame)

    def update(self, sequence_index: int, frame: Frame, estimate: PoseEstimate, keypoints: np.ndarray,
               confidence: np.ndarray) -> Any:
        return self.inner.update(sequence_index, frame, estimate, keypoints, confidence)
