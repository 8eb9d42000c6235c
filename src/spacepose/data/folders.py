"""Unlabelled input: an image folder as a Dataset, and a boxes file of crop boxes per frame."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from spacepose.data.records import Camera, DataError, Dataset, Sequence
from spacepose.data.table import group_sequences, list_images, scan_image_frames

FOLDER_SPLIT = "predict"  # the one split of an image folder's Dataset
FOLDER_FPS = 10.0  # frame rate assumed for image folders (SPARK-2024's)
BOX_COLUMNS = ("filename", "bbox_xmin", "bbox_ymin", "bbox_xmax", "bbox_ymax")


def read_boxes_csv(path: Path) -> dict[tuple[str, str], np.ndarray]:
    """``[sequence,] filename, bbox_xmin, bbox_ymin, bbox_xmax, bbox_ymax`` (image px) ->
    {(sequence, filename): (4,) box}; sequence "" when the file has no sequence column (then a file
    name stands for that frame in whichever sequence has it).

    DataError naming the file and row for missing columns, non-numbers, empty boxes and a frame
    listed twice."""
    path = Path(path)
    try:
        with open(path, newline="", encoding="utf-8") as handle:
            reader = csv.DictReader(handle)
            missing = [c for c in BOX_COLUMNS if c not in (reader.fieldnames or [])]
            if missing:
                raise DataError(f"{path}: missing columns {missing}; found {reader.fieldnames}")
            with_sequence = "sequence" in (reader.fieldnames or [])
            boxes: dict[tuple[str, str], np.ndarray] = {}
            for number, row in enumerate(reader, start=1):
                key = (row["sequence"] if with_sequence else "", row["filename"])
                if key in boxes:
                    raise DataError(f"{path}: row {number}: frame {'/'.join(k for k in key if k)} is listed twice"
                                    f"{'' if with_sequence else '; add a sequence column to tell sequences apart'}")
                boxes[key] = _box_of_row(path, number, row)
            return boxes
    except OSError as exc:
        raise DataError(f"cannot read boxes file {path}: {exc.strerror}") from None


def _box_of_row(path: Path, row_number: int, row: dict[str, str]) -> np.ndarray:
    try:
        box = np.array([float(row[c]) for c in BOX_COLUMNS[1:]])
    except (TypeError, ValueError):
        raise DataError(f"{path}: row {row_number}: box values must be numbers, got {[row[c] for c in BOX_COLUMNS[1:]]}") from None
    if not np.all(np.isfinite(box)) or box[2] <= box[0] or box[3] <= box[1]:
        raise DataError(f"{path}: row {row_number}: expected finite xmin < xmax and ymin < ymax, got {box.tolist()}")
    return box


def first_image(images: Path) -> Path | None:
    """The first image of ``images`` or of its sub-folders (to read the frame size), else None."""
    folders = [images] + sorted(p for p in images.iterdir() if p.is_dir())
    return next((p for d in folders for p in list_images(d)), None)


def image_folder_dataset(images: Path, camera: Camera, keypoints_3d: np.ndarray, names: list[str],
                         fps: float = FOLDER_FPS) -> Dataset:
    """Unlabelled frames of ``images/<sequence>/<file>``, or of a flat folder (one sequence named
    after the folder), as a Dataset with the single split "predict"; frames ordered by file number,
    frame n at n / ``fps`` seconds."""
    images = Path(images)
    if not images.is_dir():
        raise DataError(f"{images}: image folder not found")
    folders = [images] if list_images(images) else None
    frames = scan_image_frames(images, fps, folders)
    sequences: dict[str, Sequence] = group_sequences(frames, images)
    return Dataset(
        root=images, source="images", camera=camera, keypoints_3d=np.asarray(keypoints_3d, dtype=np.float64),
        keypoint_names=list(names), splits={FOLDER_SPLIT: list(sequences.values())}, fps=fps,
    )


def extract_video_frames(video: Path, out: Path) -> Path:
    """The frames of a video file (OpenCV VideoCapture) as PNGs ``out/<video stem>/frame_000000.png``
    ..., one sequence in time order; returns the folder of the sequence's frames' parent (an
    ``image_folder_dataset`` root). DataError naming the file when it cannot be opened or holds no
    frame."""
    import cv2

    video = Path(video)
    if not video.is_file():
        raise DataError(f"--video {video}: file not found")
    capture = cv2.VideoCapture(str(video))
    if not capture.isOpened():
        raise DataError(f"--video {video}: OpenCV cannot open it as a video (codec or container not supported?)")
    folder = Path(out) / video.stem
    folder.mkdir(parents=True, exist_ok=True)
    count = 0
    try:
        while True:
            ok, frame = capture.read()
            if not ok:
                break
            if not cv2.imwrite(str(folder / f"frame_{count:06d}.png"), frame):
                raise DataError(f"cannot write {folder / f'frame_{count:06d}.png'}")
            count += 1
    finally:
        capture.release()
    if count == 0:
        raise DataError(f"--video {video}: no frame could be read")
    return Path(out)


def video_fps(video: Path) -> float | None:
    """The frame rate a video file declares, or None."""
    import cv2

    capture = cv2.VideoCapture(str(video))
    fps = capture.get(cv2.CAP_PROP_FPS) if capture.isOpened() else 0.0
    capture.release()
    return float(fps) if fps and fps > 0 else None
