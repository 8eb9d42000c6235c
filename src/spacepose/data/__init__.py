"""Dataset readers: one entry point, ``load_dataset``, for the three layouts the project reads.

- "neutral": the project's own format (``spacepose.data.neutral``, docs/datasets.md).
- "spark": SPARK-2024 stream 2 as distributed (``spacepose.data.spark``).
- "spades": SPADES-RGB as distributed (``spacepose.data.spades``).

All give the same records (``spacepose.data.records``). Quaternions are kept as stored in the label
files (xyzw, not re-normalised) so that ``spacepose validate-data`` can report their norms; normalise
before use, as ``spacepose.geometry`` does.
"""

from __future__ import annotations

import json
from collections.abc import Collection
from pathlib import Path

from spacepose.data.records import FORMAT_TAG, Camera, DataError, Dataset

FORMATS = ("neutral", "spark", "spades")


def _is_neutral(root: Path) -> bool:
    path = root / "dataset.json"
    if not path.is_file():
        return False
    try:
        info = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return False
    return isinstance(info, dict) and info.get("format") == FORMAT_TAG


def _is_spark(root: Path) -> bool:
    from spacepose.data.spark import find_data_folder

    data = find_data_folder(root)
    if data != root:
        return True  # a Data/ tree
    folders = [root] + [p for p in root.iterdir() if p.is_dir()]
    # train.csv / val.csv next to an images/ folder: Data itself or one split folder.
    return any((f / "images").is_dir() and any((f / f"{s}.csv").is_file() for s in ("train", "val")) for f in folders)


def detect_format(path: Path) -> str:
    """"neutral", "spark" or "spades" for a dataset folder, by the first rule that matches:

    dataset.json with format tag "spacepose-seq/1" -> neutral; a ``Data/`` folder, or train.csv /
    val.csv next to an ``images/`` folder (in the root or a sub-folder) -> spark; ``RT###`` folders with
    ``img###_RT###.*`` images (see ``spades.find_image_root``) -> spades. DataError otherwise.
    """
    from spacepose.data.spades import find_image_root

    root = Path(path)
    if not root.is_dir():
        raise DataError(f"{root}: dataset folder not found")
    if _is_neutral(root):
        return "neutral"
    if _is_spark(root):
        return "spark"
    if find_image_root(root) is not None:
        return "spades"
    raise DataError(
        f"{root}: cannot tell the dataset format; looked for dataset.json with format {FORMAT_TAG!r} "
        f"(neutral), a Data/ folder or train.csv/val.csv next to images/ (spark), and RT###/img###_RT###.* "
        f"image folders (spades); pass --format {'|'.join(FORMATS)}"
    )


def load_dataset(
    path: Path | str,
    format: str = "auto",
    camera: Path | Camera | None = None,
    points: Path | None = None,
    splits: Path | dict[str, list[str]] | None = None,
    mockup_scale: str = "multiply",
    images_of: Collection[str] | None = None,
) -> Dataset:
    """Read a dataset folder into records.

    format: "auto" (``detect_format``), "neutral", "spark" or "spades". camera: a Camera or a
    camera.json overriding the dataset's. points: a points.json overriding (or, for SPARK, supplying)
    the keypoints. splits: a folder of ``<split>.txt`` sequence lists or a dict {split: [sequence]}.
    mockup_scale: "multiply" or "divide", how points.json's ``mockup_scale_ratio`` turns its
    keypoints into metres (``table.read_points_json``; config key ``data.mockup_scale``).
    images_of: the splits whose image files must exist (default every split): evaluating the test
    split needs no train images on disk. Raises DataError naming the file (and row or key) at fault.
    """
    from spacepose.data.table import require_images

    dataset = _read(Path(path), format, camera, points, splits, mockup_scale)
    wanted = dataset.splits if images_of is None else [s for s in images_of if s in dataset.splits]
    require_images([f for split in wanted for sequence in dataset.split(split) for f in sequence.frames])
    return dataset


def _read(root: Path, format: str, camera: Path | Camera | None, points: Path | None,
          splits: Path | dict[str, list[str]] | None, mockup_scale: str) -> Dataset:
    if format == "auto":
        format = detect_format(root)
    if format == "neutral":
        from spacepose.data.neutral import read_neutral

        return read_neutral(root, camera=camera, points=points, splits=splits, mockup_scale=mockup_scale)
    if format == "spark":
        from spacepose.data.spark import read_spark

        return read_spark(root, camera=camera, points=points, splits=splits, mockup_scale=mockup_scale)
    if format == "spades":
        from spacepose.data.spades import read_spades

        return read_spades(root, camera=camera, points=points, splits=splits, mockup_scale=mockup_scale)
    raise DataError(f"unknown dataset format {format!r}; valid formats: auto, {', '.join(FORMATS)}")


__all__ = ["FORMATS", "detect_format", "load_dataset"]
