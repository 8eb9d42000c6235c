"""SPARK-2024 stream 2 as distributed (docs/datasets.md).

Layout of the official utilities::

    Data/train/train.csv               filename, sequence, Tx, Ty, Tz, Qx, Qy, Qz, Qw
    Data/train/images/<sequence>/<filename>
    Data/val/val.csv
    Data/val/images/<sequence>/<filename>

The root passed in may be the parent of ``Data``, ``Data`` itself, or one split folder (the folder
holding ``images/`` and ``<split>.csv``). Every sub-folder of ``Data`` with an ``images/`` folder is a
split named after it; its table is ``<split>.csv`` (or the folder's only CSV). A split folder with no
CSV, or a CSV with only ``filename, sequence``, gives unlabelled frames (q = t = None): real test
frames. Frames are ordered by the number in the file name (``img002_RT001.jpg`` -> 2), never by row
order; timestamps are frame number / 10 Hz.

SPARK publishes neither 3D keypoints nor a camera file: ``points.json`` must come from the user (the
argument, or a file in the root or ``Data``; SPADES's describes the same satellite and is read
under the same ``mockup_scale`` convention), and the camera defaults to the official intrinsics
unless a ``camera.json`` is given or found there.

Real and synthetic sequences are told apart by name only (``RT###`` real, ``GT###`` synthetic in
the official release); to score them separately, regroup them with split lists (``splits``, e.g.
``real.txt`` and ``syn.txt``), see docs/datasets.md.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from spacepose.data.records import SPLITS, Camera, DataError, Dataset, Sequence
from spacepose.data.table import (
    assign_splits,
    group_sequences,
    pool_sequences,
    read_camera_json,
    read_dataset_points,
    read_table,
    resolve_split_lists,
    scan_image_frames,
    table_to_frames,
)

SOURCE = "spark2024"
FPS = 10.0
IMAGE_SIZE = (1440, 1080)  # (W, H)
# Intrinsics of the official SPARK utilities; no distortion.
FX = FY = 1745.8644618517126
CX = 737.2727957367897
CY = 528.4719595313072


def official_camera() -> Camera:
    """The SPARK-2024 camera of the official utilities: 1440x1080, no distortion."""
    K = np.array([[FX, 0.0, CX], [0.0, FY, CY], [0.0, 0.0, 1.0]])
    return Camera(K=K, dist=np.zeros(5), width=IMAGE_SIZE[0], height=IMAGE_SIZE[1])


def find_data_folder(root: Path) -> Path:
    """``root/Data`` if it exists, else ``root`` (which is then ``Data`` or a split folder)."""
    root = Path(root)
    return root / "Data" if (root / "Data").is_dir() else root


def find_split_folders(root: Path) -> dict[str, Path]:
    """Split name -> folder holding ``images/``; DataError when there is none.

    Sub-folders of ``Data`` come first in train, val, test order, then any others by name. A root
    that itself holds ``images/`` is one split, named after its only CSV or else after the folder.
    """
    data = find_data_folder(root)
    children = sorted(data.iterdir()) if data.is_dir() else []
    found = {p.name: p for p in children if p.is_dir() and (p / "images").is_dir()}
    if found:
        ordered = [s for s in SPLITS if s in found] + [s for s in found if s not in SPLITS]
        return {s: found[s] for s in ordered}
    if (data / "images").is_dir():
        csvs = sorted(data.glob("*.csv"))
        return {csvs[0].stem if len(csvs) == 1 else data.name: data}
    raise DataError(
        f"{root}: no SPARK split found; expected Data/<split>/images/<sequence>/<file> "
        f"(with Data/<split>/<split>.csv), or <split>/images/ under {data}"
    )


def _split_table_path(folder: Path, split: str) -> Path | None:
    named = folder / f"{split}.csv"
    if named.is_file():
        return named
    csvs = sorted(folder.glob("*.csv"))
    if len(csvs) > 1:
        names = ", ".join(p.name for p in csvs)
        raise DataError(f"{folder}: several CSV files ({names}) and none named {split}.csv")
    return csvs[0] if csvs else None


def read_split(folder: Path, split: str) -> dict[str, Sequence]:
    """One SPARK split folder -> sequences by name (labelled where its CSV has pose columns)."""
    table_path = _split_table_path(folder, split)
    if table_path is None:
        frames = scan_image_frames(folder / "images", FPS)
        return group_sequences(frames, folder / "images")
    table = read_table(table_path)
    table.require(["filename", "sequence"])
    if table.num_rows == 0:
        raise DataError(f"{table_path}: split '{split}' has no frames")
    # SPARK's tables have no timestamp column; frame number / 10 Hz is the clock.
    frames = table_to_frames(table, folder / "images", fps=FPS, require_pose=False)
    return group_sequences(frames, table_path)


def _find_file(name: str, root: Path) -> Path | None:
    for folder in (Path(root), find_data_folder(root)):
        if (folder / name).is_file():
            return folder / name
    return None


def read_spark(
    root: Path,
    camera: Path | Camera | None = None,
    points: Path | None = None,
    splits: Path | dict[str, list[str]] | None = None,
    mockup_scale: str = "multiply",
) -> Dataset:
    """Read SPARK-2024 stream 2 into records (see the module docstring).

    camera: a Camera, a camera.json, or None (``camera.json`` in the root or ``Data``, else
    ``official_camera()``). points: points.json (else one in the root or ``Data``; required).
    splits: a folder of ``<split>.txt`` lists or a dict regrouping the sequences of all splits.
    mockup_scale: how points.json's ``mockup_scale_ratio`` applies (``table.read_points_json``).
    """
    root = Path(root)
    if not root.is_dir():
        raise DataError(f"{root}: dataset folder not found")
    points_path = Path(points) if points is not None else _find_file("points.json", root)
    if points_path is None:
        raise DataError(
            f"{root}: SPARK-2024 publishes no 3D keypoints; pass a points.json (--points FILE; the SPADES "
            f"one describes the same satellite) or put points.json in {root}"
        )
    keypoints_3d, names, ratio = read_dataset_points(points_path, mockup_scale)
    if isinstance(camera, Camera):
        cam = camera
    else:
        camera_path = Path(camera) if camera is not None else _find_file("camera.json", root)
        cam = official_camera() if camera_path is None else read_camera_json(camera_path, default_size=IMAGE_SIZE)

    per_split = {split: read_split(folder, split) for split, folder in find_split_folders(root).items()}
    if splits is not None:
        pooled = pool_sequences(per_split, root)
        result = assign_splits(pooled, resolve_split_lists(splits, root / "splits"), root)
    else:
        result = {split: list(sequences.values()) for split, sequences in per_split.items()}
    return Dataset(
        root=root.resolve(),
        source=SOURCE,
        camera=cam,
        keypoints_3d=keypoints_3d,
        keypoint_names=names,
        splits=result,
        extras_root=None,
        fps=FPS,
        mockup_scale_ratio=ratio,
        mockup_scale=mockup_scale,
    )
