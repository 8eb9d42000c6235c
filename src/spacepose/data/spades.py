"""SPADES-RGB as distributed (docs/datasets.md).

The exact layout of the RGB release is not published, so the reader looks in a few documented
places, in this order:

- Images: one folder per trajectory, ``RT###/img###_RT###.png`` (any PNG/JPEG suffix). The image
  root is the first of ``root``, ``root/images`` and then the other sub-folders of ``root`` (by
  name) that holds a folder ``<letters><digits>`` containing an ``img<digits>_<that folder>.*`` file.
- Labels (``filename, Tx, Ty, Tz, Qx, Qy, Qz, Qw, timestamp``; metres, xyzw, timestamp in units of
  100 µs): every ``*.csv`` / ``*.json`` table in ``root`` and ``root/labels`` (other than camera.json,
  points.json and dataset.json), one for all sequences or one per sequence or split. The sequence of
  a row is its ``sequence`` column, else the table's name when that is a sequence folder (``RT007.csv``),
  else the ``_RT###`` in the file name. With no table, the per-sequence HDF5 files ``h5/RT###.h5``
  (in ``root`` or ``root/labels``), dataset ``/labels/data`` (see ``table.read_table``; a plain array
  without file names describes the sequence folder's images in frame-number order). With neither, the
  frames are unlabelled.
- ``camera.json`` and ``points.json`` in ``root`` or ``root/labels`` (or the arguments); both
  required, SPADES publishes no intrinsics or keypoints. ``mockup_scale_ratio`` r is applied under
  ``mockup_scale`` ("multiply": metres = keypoints * r, what the public SPADES code implies;
  "divide": keypoints / r), so ``Dataset.keypoints_3d`` are in the translations' metres.
  ``Nu``/``Nv`` default to the size of the first image.
- Splits: the argument, else ``root/splits/<split>.txt``, else every sequence in one split "all".
"""

from __future__ import annotations

import os
import re
from pathlib import Path

from spacepose.data.records import Camera, DataError, Dataset, Frame
from spacepose.data.table import (
    IMAGE_SUFFIXES,
    LabelTable,
    assign_splits,
    frame_number_from_filename,
    group_sequences,
    list_images,
    read_camera_json,
    read_dataset_points,
    read_image_size,
    read_table,
    resolve_split_lists,
    scan_image_frames,
    table_to_frames,
)

SOURCE = "spades"
FPS = 10.0
TIMESTAMP_UNIT = 1e-4  # seconds per SPADES timestamp unit (100 µs)
_SEQUENCE_NAME = re.compile(r"^[A-Za-z]+\d+$")
_NOT_LABELS = {"camera.json", "points.json", "dataset.json"}


def _is_sequence_folder(folder: Path) -> bool:
    """A folder ``RT###`` holding at least one ``img###_RT###.*`` image (stops at the first)."""
    if not _SEQUENCE_NAME.match(folder.name):
        return False
    pattern = re.compile(rf"^img\d+_{re.escape(folder.name)}$")
    with os.scandir(folder) as entries:
        for entry in entries:
            stem, suffix = os.path.splitext(entry.name)
            if suffix.lower() in IMAGE_SUFFIXES and pattern.match(stem):
                return True
    return False


def sequence_folders(image_root: Path) -> list[Path]:
    """The ``RT###`` sequence folders of an image root, sorted by name."""
    return sorted(p for p in Path(image_root).iterdir() if p.is_dir() and _is_sequence_folder(p))


def find_image_root(root: Path) -> Path | None:
    """The image root by the rule in the module docstring, or None."""
    root = Path(root)
    others = sorted(p for p in root.iterdir() if p.is_dir() and p.name != "images")
    for candidate in [root, root / "images", *others]:
        if candidate.is_dir() and any(
            p.is_dir() and _is_sequence_folder(p) for p in candidate.iterdir()
        ):
            return candidate
    return None


def _label_folders(root: Path) -> list[Path]:
    return [f for f in (root, root / "labels") if f.is_dir()]


def find_label_tables(root: Path) -> list[Path]:
    """CSV/JSON label tables in ``root`` and ``root/labels``, sorted."""
    found = []
    for folder in _label_folders(root):
        found += sorted(
            p for p in folder.iterdir()
            if p.is_file() and p.suffix.lower() in (".csv", ".json") and p.name.lower() not in _NOT_LABELS
        )
    return found


def find_hdf5_labels(root: Path) -> list[Path]:
    """Per-sequence ``h5/<sequence>.h5`` files in ``root`` or ``root/labels``, sorted."""
    found = []
    for folder in _label_folders(root):
        h5 = folder / "h5"
        if h5.is_dir():
            found += sorted(p for p in h5.iterdir() if p.suffix.lower() in (".h5", ".hdf5"))
    return found


def _find_file(name: str, root: Path) -> Path | None:
    for folder in _label_folders(root):
        if (folder / name).is_file():
            return folder / name
    return None


def _frames_of_table(table: LabelTable, image_root: Path) -> list[Frame]:
    if _SEQUENCE_NAME.match(table.path.stem) and (image_root / table.path.stem).is_dir():
        table.sequence = table.sequence or table.path.stem
    filenames = None
    if not table.has("filename"):
        if table.sequence is None:
            table.require(["filename"])
        # A plain array names no files: row i is the sequence folder's i-th image by frame number.
        folder = image_root / table.sequence
        if not folder.is_dir():
            raise DataError(f"{table.path}: sequence folder {folder} not found")
        images = list_images(folder)
        images.sort(key=lambda p: (frame_number_from_filename(p.name) or 0, p.name))
        filenames = [p.name for p in images]
    if table.num_rows == 0:
        raise DataError(f"{table.path}: no label rows")
    return table_to_frames(
        table, image_root, fps=FPS, timestamp_unit=TIMESTAMP_UNIT, require_pose=True, filenames=filenames
    )


def read_spades(
    root: Path,
    camera: Path | Camera | None = None,
    points: Path | None = None,
    splits: Path | dict[str, list[str]] | None = None,
    mockup_scale: str = "multiply",
) -> Dataset:
    """Read SPADES-RGB into records (discovery rules in the module docstring)."""
    root = Path(root)
    if not root.is_dir():
        raise DataError(f"{root}: dataset folder not found")
    image_root = find_image_root(root)
    if image_root is None:
        raise DataError(
            f"{root}: no SPADES sequence folder found; expected RT###/img###_RT###.png under {root} "
            f"or {root / 'images'}"
        )
    points_path = Path(points) if points is not None else _find_file("points.json", root)
    if points_path is None:
        raise DataError(f"{root}: points.json not found (looked in {root} and {root / 'labels'}); pass --points FILE")
    keypoints_3d, names, ratio = read_dataset_points(points_path, mockup_scale)
    cam = camera if isinstance(camera, Camera) else _read_camera(root, camera, image_root)

    tables = find_label_tables(root)
    label_files = tables or find_hdf5_labels(root)
    if label_files:
        frames = [f for path in label_files for f in _frames_of_table(read_table(path), image_root)]
    else:
        frames = scan_image_frames(image_root, FPS, sequence_folders(image_root))
    sequences = group_sequences(frames, root)

    lists = resolve_split_lists(splits, root / "splits")
    result = assign_splits(sequences, lists, root) if lists else {"all": list(sequences.values())}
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


def _read_camera(root: Path, camera: Path | None, image_root: Path) -> Camera:
    path = Path(camera) if camera is not None else _find_file("camera.json", root)
    if path is None:
        raise DataError(
            f"{root}: camera.json not found (looked in {root} and {root / 'labels'}); SPADES publishes "
            f"no intrinsics: pass --camera FILE"
        )
    first = next((img for folder in sequence_folders(image_root) for img in list_images(folder)), None)
    size = read_image_size(first) if first is not None else None
    return read_camera_json(path, default_size=size)
