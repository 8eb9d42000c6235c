"""The in-memory records every reader produces and every consumer takes.

A ``Dataset`` is a camera, the body-frame 3D keypoints and, per split, a list of ``Sequence``s of
``Frame``s sorted by frame number. Labels are optional (SPARK real test frames have none): a frame
without a pose has ``q`` and ``t`` set to None.

Conventions (DESIGN.md): ``p_cam = R(q) p_body + t`` in metres, q scalar-last (x, y, z, w),
pixels in OpenCV's convention (pixel centre at integer coordinates).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

# The neutral table's columns (DESIGN.md); keypoint columns kp{i}_u, kp{i}_v, kp{i}_vis follow.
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
    visibility: (N,) bool; bbox: (4,) xmin, ymin, xmax, ymax in pixels.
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

    @property
    def filename(self) -> str:
        return self.image_path.name

    @property
    def has_pose(self) -> bool:
        return self.q is not None and self.t is not None


@dataclass
class Sequence:
    """Frames of one trajectory, sorted by ``Frame.index``."""

    name: str
    frames: list[Frame]

    def __len__(self) -> int:
        return len(self.frames)


@dataclass
class Dataset:
    """A dataset on disk, read into records.

    root: the folder read; source: "synthetic", "spades", "spark2024" or another tag;
    camera: the camera of every frame; keypoints_3d: (N, 3) body-frame points in metres (already
    scaled by ``mockup_scale_ratio``); splits: split name -> sequences; extras_root: folder holding
    optional per-frame extras (depth, masks, ground-truth flow), or None; fps: frames per second.
    """

    root: Path
    source: str
    camera: Camera
    keypoints_3d: np.ndarray
    keypoint_names: list[str]
    splits: dict[str, list[Sequence]] = field(default_factory=dict)
    extras_root: Path | None = None
    fps: float = 10.0

    @property
    def num_keypoints(self) -> int:
        return int(self.keypoints_3d.shape[0])

    def split(self, name: str) -> list[Sequence]:
        if name not in self.splits:
            raise DataError(f"{self.root}: no split '{name}'; available: {', '.join(self.splits) or 'none'}")
        return self.splits[name]

    def has_labels(self, split: str) -> bool:
        return all(f.has_pose for s in self.split(split) for f in s.frames)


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
