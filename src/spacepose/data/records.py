"""The in-memory records every reader produces and every consumer takes.

A ``Dataset`` is a camera, the body-frame 3D keypoints and, per split, a list of ``Sequence``s of
``Frame``s sorted by frame number. Labels are optional (SPARK real test frames have none): a frame
without a pose has ``q`` and ``t`` set to None.

Conventions (docs/datasets.md): ``p_cam = R(q) p_body + t`` in metres, q scalar-last (x, y, z, w),
pixels in OpenCV's convention (pixel centre at integer coordinates).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

# How points.json's keypoints become metres with its mockup_scale_ratio r (docs/datasets.md).
MOCKUP_SCALES = ("multiply", "divide")

# The neutral table's columns (docs/datasets.md); keypoint columns kp{i}_u, kp{i}_v, kp{i}_vis follow.
POSE_COLUMNS = ("Tx", "Ty", "Tz", "Qx", "Qy", "Qz", "Qw")
TABLE_COLUMNS = ("filename", "sequence", "frame", "timestamp") + POSE_COLUMNS
BBOX_COLUMNS = ("bbox_xmin", "bbox_ymin", "bbox_xmax", "bbox_ymax")
SPLITS = ("train", "val", "test")
FORMAT_TAG = "spacepose-seq/1"


def keypoint_columns(num_keypoints: int) -> list[str]:
    cols = []
    for i in range(num_keypoints):
        cols += [f"kp{i}_u", f"kp{i}_v", f"kp{i}_vis"]
    return cols


class DataError(ValueError):
    """Bad dataset input. The message names the file (and row or key) and what was expected."""


@dataclass(frozen=True)
class Camera:
    """Pinhole camera with OpenCV distortion.

    K: (3, 3) float64 intrinsics in pixels; dist: (k,) float64 OpenCV coefficients (k may be 0);
    width, height: image size in pixels.
    """

    K: np.ndarray
    dist: np.ndarray
    width: int
    height: int


@dataclass(frozen=True)
class Frame:
    """One image of a sequence with its labels (any label may be None).

    image_path: absolute path; index: frame number within the sequence (orders the frames);
    timestamp: seconds; q: (4,) xyzw; t: (3,) metres; keypoints_2d: (N, 2) pixels;
    visibility: (N,) bool; bbox: (4,) xmin, ymin, xmax, ymax in pixels; label_row: the label
    file and 1-based data row this frame was read from (None without one), for messages only.
    """

    image_path: Path
    sequence: str
    index: int
    timestamp: float
    q: np.ndarray | None = None
    t: np.ndarray | None = None
    keypoints_2d: np.ndarray | None = None
    visibility: np.ndarray | None = None
    bbox: np.ndarray | None = None
    label_row: tuple[Path, int] | None = field(default=None, compare=False, repr=False)

    @property
    def filename(self) -> str:
        return self.image_path.name

    @property
    def has_pose(self) -> bool:
        return self.q is not None and self.t is not None


@dataclass
class Sequence:
    """Frames of one trajectory, sorted by ``Frame.index``. ``camera``: the camera of these frames
    when it is not their dataset's (a dataset that joins a synthetic set and a user's footage, as
    ``spacepose adapt`` trains on); None: the dataset's. ``keypoints_3d``: (N, 3) body metres of
    this sequence's own spacecraft when it is not the dataset's (a fleet, ``spacepose generate
    --fleet``); None: the dataset's."""

    name: str
    frames: list[Frame]
    camera: Camera | None = None
    keypoints_3d: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.frames)


@dataclass
class Dataset:
    """A dataset on disk, read into records.

    root: the folder read; source: "synthetic", "spades", "spark2024" or another tag;
    camera: the camera of every frame; keypoints_3d: (N, 3) body-frame points in metres (points.json's
    keypoints scaled by its ``mockup_scale_ratio`` under the ``mockup_scale`` convention);
    splits: split name -> sequences; extras_root: folder holding optional per-frame extras (depth,
    masks, ground-truth flow), or None; fps: frames per second.
    """

    root: Path
    source: str
    camera: Camera
    keypoints_3d: np.ndarray
    keypoint_names: list[str]
    splits: dict[str, list[Sequence]] = field(default_factory=dict)
    extras_root: Path | None = None
    fps: float = 10.0
    mockup_scale_ratio: float = 1.0
    mockup_scale: str = "multiply"

    @property
    def num_keypoints(self) -> int:
        return int(self.keypoints_3d.shape[0])

    def points_of(self, sequence: Sequence) -> np.ndarray:
        """The 3D keypoints (N, 3) of ``sequence``'s spacecraft: its own or the dataset's."""
        return self.keypoints_3d if sequence.keypoints_3d is None else sequence.keypoints_3d

    def own_points(self) -> dict[str, np.ndarray]:
        """Sequence name -> its own 3D keypoints, for the sequences that have them (a fleet)."""
        return {s.name: s.keypoints_3d for seqs in self.splits.values() for s in seqs if s.keypoints_3d is not None}

    @property
    def one_spacecraft(self) -> bool:
        """True unless some sequence has keypoints of its own (a fleet)."""
        return all(s.keypoints_3d is None for seqs in self.splits.values() for s in seqs)

    def split(self, name: str) -> list[Sequence]:
        if name not in self.splits:
            raise DataError(f"{self.root}: no split '{name}'; available: {', '.join(self.splits) or 'none'}")
        return self.splits[name]

    def has_labels(self, split: str) -> bool:
        return all(f.has_pose for s in self.split(split) for f in s.frames)

    def with_mockup_scale(self, mockup_scale: str) -> Dataset:
        """This dataset with its 3D keypoints read under ``mockup_scale`` instead (itself when the
        convention is the same or the ratio is 1): a model's config decides the convention of the
        points.json it is evaluated with."""
        if mockup_scale == self.mockup_scale or self.mockup_scale_ratio == 1.0:
            return self
        raw = file_keypoints(self.keypoints_3d, self.mockup_scale_ratio, self.mockup_scale)
        points = metric_keypoints(raw, self.mockup_scale_ratio, mockup_scale)
        return dataclasses.replace(self, keypoints_3d=points, mockup_scale=mockup_scale)


def metric_keypoints(keypoints: np.ndarray, ratio: float, mockup_scale: str) -> np.ndarray:
    """points.json's ``keypoints`` (N, 3) -> metres: ``keypoints * ratio`` ("multiply") or
    ``keypoints / ratio`` ("divide"). ValueError for another convention."""
    if mockup_scale == "multiply":
        return np.asarray(keypoints, dtype=np.float64) * float(ratio)
    if mockup_scale == "divide":
        return np.asarray(keypoints, dtype=np.float64) / float(ratio)
    raise ValueError(f"mockup_scale {mockup_scale!r}; expected one of {', '.join(MOCKUP_SCALES)}")


def file_keypoints(points: np.ndarray, ratio: float, mockup_scale: str) -> np.ndarray:
    """The inverse of ``metric_keypoints``: metres (N, 3) -> what points.json stores."""
    return metric_keypoints(points, 1.0 / float(ratio), mockup_scale)


def extras_path(extras_root: Path, frame: Frame, kind: str, gap: int = 0, direction: str = "") -> Path:
    """Where the generator writes a frame's optional extras, and where loaders look for them.

    kind "depth": ``<seq>/depth/<stem>.npz`` (key "depth", float32 (H, W) camera z in metres, 0 on
    background); kind "mask": ``<seq>/mask/<stem>.png`` (uint8 part ids, 0 = background);
    kind "flow": ``<seq>/flow/<stem>_g<gap>_<direction>.npz`` with direction "prev" (t -> t-g) or
    "next" (t -> t+g), keys "flow" (float32 (H, W, 2), full-image pixels, displacement of each pixel
    of frame t) and "valid" (bool (H, W): on the spacecraft and not occluded in the neighbour).
    """
    stem = frame.image_path.stem
    base = extras_root / frame.sequence / kind
    if kind == "depth":
        return base / f"{stem}.npz"
    if kind == "mask":
        return base / f"{stem}.png"
    if kind == "flow":
        if direction not in ("prev", "next") or gap < 1:
            raise ValueError("flow extras need gap >= 1 and direction 'prev' or 'next'")
        return base / f"{stem}_g{gap}_{direction}.npz"
    raise ValueError(f"unknown extras kind {kind!r}; expected depth, mask or flow")
