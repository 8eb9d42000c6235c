"""Small fixture datasets in each published layout, written by hand for the tests.

Importable by any test as ``from data_fixtures import ...`` (pytest puts tests/ on sys.path). Every
writer returns the ground truth it wrote, so tests compare what a reader gives with what was meant.

Scenes are tiny: a 64x48 camera, 8 cube-corner keypoints 0.5 m from the centre, the target 8-10 m
away, so every keypoint projects inside the image.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from spacepose.data.neutral import (
    write_camera_json,
    write_dataset_json,
    write_points_json,
    write_split_lists,
    write_table_csv,
)
from spacepose.data.records import Camera, Frame
from spacepose.geometry import bounding_box, project_points, quat_from_axis_angle

WIDTH, HEIGHT = 64, 48
SPADES_COLUMNS = ("filename", "Tx", "Ty", "Tz", "Qx", "Qy", "Qz", "Qw", "timestamp")
SPARK_COLUMNS = ("filename", "sequence", "Tx", "Ty", "Tz", "Qx", "Qy", "Qz", "Qw")


def small_camera(width: int = WIDTH, height: int = HEIGHT, distortion: bool = False) -> Camera:
    """A pinhole camera with f = 1.25 * width px, principal point at the image centre."""
    f = 1.25 * width
    K = np.array([[f, 0.0, (width - 1) / 2], [0.0, f * 1.01, (height - 1) / 2], [0.0, 0.0, 1.0]])
    dist = np.array([0.01, -0.002, 0.0005, -0.0003, 0.0]) if distortion else np.zeros(5)
    return Camera(K=K, dist=dist, width=width, height=height)


def cube_keypoints(half_side: float = 0.5) -> np.ndarray:
    """(8, 3) body-frame corners of a cube, metres."""
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64)
    return half_side * signs


def trajectory(num_frames: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(F, 4) unit xyzw quaternions and (F, 3) translations (m) of a slow tumble 8-10 m away."""
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=3)
    angles = 0.3 * rng.uniform(-1, 1) + 0.05 * np.arange(num_frames)
    q = quat_from_axis_angle(np.broadcast_to(axis, (num_frames, 3)), angles)
    t = np.stack([0.1 * np.sin(0.2 * np.arange(num_frames)), 0.05 * np.ones(num_frames),
                  9.0 + 0.1 * np.arange(num_frames) + rng.uniform(-1, 0)], axis=1)
    return q, t


def write_image(path: Path, width: int = WIDTH, height: int = HEIGHT, seed: int = 0) -> None:
    """A small noise image; PNG or JPEG from the suffix."""
    rng = np.random.default_rng(seed)
    image = rng.integers(0, 255, size=(height, width, 3), dtype=np.uint8)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), image):
        raise OSError(f"cannot write {path}")


def num(x: float) -> str:
    return repr(float(x))


@dataclass
class Truth:
    """What a fixture wrote: camera, keypoints (metres), frames per split, keyed by file name."""

    camera: Camera
    keypoints_3d: np.ndarray
    splits: dict[str, list[str]] = field(default_factory=dict)  # split -> sequence names
    frames: dict[str, Frame] = field(default_factory=dict)  # "<sequence>/<filename>" -> frame

    def frame(self, sequence: str, filename: str) -> Frame:
        return self.frames[f"{sequence}/{filename}"]


def make_sequence(
    images_root: Path,
    sequence: str,
    num_frames: int,
    camera: Camera,
    keypoints_3d: np.ndarray,
    name_pattern: str = "img{index:03d}_{sequence}.png",
    first_index: int = 0,
    fps: float = 10.0,
    seed: int = 0,
    labels: bool = True,
) -> list[Frame]:
    """Write a sequence's images and return its frames with poses, 2D keypoints and boxes."""
    q, t = trajectory(num_frames, seed)
    uv = project_points(q, t, keypoints_3d, camera.K, camera.dist)
    frames = []
    for i in range(num_frames):
        index = first_index + i
        path = images_root / sequence / name_pattern.format(index=index, sequence=sequence)
        write_image(path, camera.width, camera.height, seed=seed * 1000 + i)
        vis = np.ones(len(keypoints_3d), bool)
        vis[i % len(keypoints_3d)] = False  # one occluded keypoint per frame, so 0/1 both occur
        if labels:
            box = bounding_box(uv[i])
            frames.append(Frame(path.resolve(), sequence, index, index / fps, q[i], t[i], uv[i], vis, box))
        else:
            frames.append(Frame(path.resolve(), sequence, index, index / fps))
    return frames


# --------------------------------------------------------------------------------------------------
# Neutral format


def write_neutral_fixture(
    root: Path,
    splits: dict[str, list[str]] | None = None,
    num_frames: int = 4,
    keypoints: bool = True,
    bbox: bool = True,
    distortion: bool = False,
    unlabelled_splits: tuple[str, ...] = (),
) -> Truth:
    """A neutral dataset with the project's writers: dataset.json, camera, points, lists, tables."""
    splits = splits or {"train": ["RT000", "RT001"], "val": ["RT002"]}
    camera = small_camera(distortion=distortion)
    points = cube_keypoints()
    truth = Truth(camera, points, {k: list(v) for k, v in splits.items()})
    write_dataset_json(root / "dataset.json", {"source": "synthetic", "image_size": [camera.width, camera.height],
                                               "fps": 10.0, "num_keypoints": len(points)})
    write_camera_json(root / "camera.json", camera)
    write_points_json(root / "points.json", points, [f"corner{i}" for i in range(len(points))])
    write_split_lists(root, splits)
    seed = 0
    for split, names in splits.items():
        rows = []
        for name in names:
            frames = make_sequence(root / "images", name, num_frames, camera, points, seed=seed,
                                   labels=split not in unlabelled_splits)
            seed += 1
            for f in frames:
                truth.frames[f"{f.sequence}/{f.filename}"] = f
                rows.append(Frame(f.image_path, f.sequence, f.index, f.timestamp, f.q, f.t,
                                  f.keypoints_2d if keypoints else None, f.visibility if keypoints else None,
                                  f.bbox if bbox else None))
        write_table_csv(root / f"{split}.csv", rows[::-1], len(points))  # reversed: order must not matter
    return truth


# --------------------------------------------------------------------------------------------------
# SPARK-2024 stream 2


def write_spark_fixture(root: Path, num_frames: int = 4, with_camera: bool = True, with_points: bool = True,
                        with_test: bool = True) -> Truth:
    """``root/Data/{train,val}/{split}.csv`` + images, test images without a CSV, points.json in root.

    train: GT000, GT001 as PNG; val: GT002 as JPEG; test: RT001 (``img###_RT001.jpg``), unlabelled.
    CSV columns are in a non-canonical order and rows shuffled.
    """
    camera = small_camera()
    points = cube_keypoints()
    truth = Truth(camera, points, {"train": ["GT000", "GT001"], "val": ["GT002"]})
    data = root / "Data"
    rng = np.random.default_rng(7)
    seed = 10
    for split, names in (("train", ["GT000", "GT001"]), ("val", ["GT002"])):
        suffix = ".png" if split == "train" else ".jpg"
        rows = []
        for name in names:
            frames = make_sequence(data / split / "images", name, num_frames, camera, points,
                                   name_pattern="img{index:04d}_{sequence}" + suffix, first_index=1, seed=seed)
            seed += 1
            for f in frames:
                truth.frames[f"{f.sequence}/{f.filename}"] = f
                rows.append({"filename": f.filename, "sequence": f.sequence,
                             **dict(zip(("Tx", "Ty", "Tz"), map(num, f.t))),
                             **dict(zip(("Qx", "Qy", "Qz", "Qw"), map(num, f.q)))})
        order = rng.permutation(len(rows))
        columns = ["sequence", "Qw", "Tx", "filename", "Ty", "Tz", "Qx", "Qy", "Qz"]
        write_csv(data / split / f"{split}.csv", columns, [rows[i] for i in order])
    if with_test:
        truth.splits["test"] = ["RT001"]
        for f in make_sequence(data / "test" / "images", "RT001", num_frames, camera, points,
                               name_pattern="img{index:03d}_{sequence}.jpg", first_index=2, seed=seed, labels=False):
            truth.frames[f"{f.sequence}/{f.filename}"] = f
    if with_camera:
        write_camera_json(root / "camera.json", camera)
    if with_points:
        write_points_json(root / "points.json", points, [f"corner{i}" for i in range(len(points))])
    return truth


def write_csv(path: Path, columns: list[str], rows: list[dict]) -> None:
    """A CSV with the given header; each row a dict of already formatted cells."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=columns)
        writer.writeheader()
        writer.writerows(rows)


# --------------------------------------------------------------------------------------------------
# SPADES-RGB


def write_spades_fixture(root: Path, labels: str = "csv", mockup_scale_ratio: float = 1.0, num_frames: int = 4,
                         sequences: tuple[str, ...] = ("RT000", "RT001", "RT002"), image_folder: str = "images",
                         with_size: bool = True, split_lists: dict[str, list[str]] | None = None,
                         mockup_scale: str = "multiply", coco_keypoints: bool = False) -> Truth:
    """SPADES-RGB: ``<image_folder>/RT###/img###_RT###.png``, labels, camera.json, points.json.

    labels: "csv" (one table, rows shuffled), "json" (list of records), "json_columns" (dict of
    columns), "h5" (per-sequence structured ``/labels/data``), "h5_plain" (2-D float array with a
    ``columns`` attribute) or "none". Timestamps are in SPADES's 100 µs units. points.json is
    written under ``mockup_scale``: "multiply" (the public SPADES code's: metres = keypoints *
    mockup_scale_ratio, so the file stores metres / ratio) or "divide" (it stores metres * ratio);
    Truth.keypoints_3d is in metres. ``coco_keypoints``: the json labels carry a COCO-style
    ``keypoints`` column (u, v, flag 2 per keypoint). Half of RT001 is JPEG.
    """
    camera = small_camera()
    points = cube_keypoints()
    truth = Truth(camera, points, split_lists or {"all": list(sequences)})
    images_root = root / image_folder if image_folder else root
    records = []
    for s, name in enumerate(sequences):
        frames = make_sequence(images_root, name, num_frames, camera, points, seed=20 + s)
        for f in frames:
            if name == "RT001" and f.index % 2:  # a PNG/JPEG mix inside one sequence
                jpg = f.image_path.with_suffix(".jpg")
                cv2.imwrite(str(jpg), cv2.imread(str(f.image_path)))
                f.image_path.unlink()
                f = Frame(jpg, f.sequence, f.index, f.timestamp, f.q, f.t, f.keypoints_2d, f.visibility, f.bbox)
            truth.frames[f"{f.sequence}/{f.filename}"] = f
            records.append(f)
    _write_spades_labels(root, labels, records, coco_keypoints)
    write_json(root / "camera.json", {"cameraMatrix": camera.K.tolist(), "distCoeffs": camera.dist.tolist(),
                                      **({"Nu": camera.width, "Nv": camera.height} if with_size else {})})
    stored = points / mockup_scale_ratio if mockup_scale == "multiply" else points * mockup_scale_ratio
    write_json(root / "points.json", {"keypoints": stored.tolist(), "mockup_scale_ratio": mockup_scale_ratio})
    if split_lists:
        for split, names in split_lists.items():
            (root / "splits").mkdir(exist_ok=True)
            (root / "splits" / f"{split}.txt").write_text("".join(n + "\n" for n in names))
    return truth


def spades_row(frame: Frame) -> dict:
    """A SPADES label record: file name, pose, timestamp in 100 µs units."""
    return {"filename": frame.filename, **dict(zip(("Tx", "Ty", "Tz"), map(float, frame.t))),
            **dict(zip(("Qx", "Qy", "Qz", "Qw"), map(float, frame.q))), "timestamp": round(frame.timestamp * 1e4)}


def coco_cell(frame: Frame) -> list[float]:
    """A frame's 2D keypoints as COCO stores them: [u0, v0, 2, u1, v1, 2, ...]."""
    return [float(x) for uv in frame.keypoints_2d for x in (uv[0], uv[1], 2.0)]


def _write_spades_labels(root: Path, labels: str, frames: list[Frame], coco_keypoints: bool = False) -> None:
    rng = np.random.default_rng(3)
    shuffled = [frames[i] for i in rng.permutation(len(frames))]
    rows = [spades_row(f) for f in shuffled]
    if coco_keypoints:
        if labels != "json":
            raise ValueError("coco_keypoints needs labels='json'")
        rows = [{**r, "keypoints": coco_cell(f)} for r, f in zip(rows, shuffled)]
    if labels == "csv":
        cells = [{k: v if k == "filename" else num(v) for k, v in r.items()} for r in rows]
        write_csv(root / "labels.csv", list(SPADES_COLUMNS), cells)
    elif labels == "json":
        write_json(root / "labels.json", rows)
    elif labels == "json_columns":
        write_json(root / "labels.json", {c: [r[c] for r in rows] for c in SPADES_COLUMNS})
    elif labels in ("h5", "h5_plain"):
        import h5py

        (root / "h5").mkdir(parents=True, exist_ok=True)
        for name in sorted({f.sequence for f in frames}):
            mine = [r for f, r in zip(shuffled, rows) if f.sequence == name]
            with h5py.File(root / "h5" / f"{name}.h5", "w") as handle:
                if labels == "h5":
                    dtype = [("filename", "S32")] + [(c, "f8") for c in SPADES_COLUMNS[1:]]
                    data = np.array([tuple(r[c] if c != "filename" else r[c].encode() for c in SPADES_COLUMNS)
                                     for r in mine], dtype=dtype)
                    handle.create_dataset("labels/data", data=data)
                else:
                    # No file names: rows in frame order, columns named by an attribute.
                    mine.sort(key=lambda r: r["timestamp"])
                    columns = ["timestamp", "Qx", "Qy", "Qz", "Qw", "Tx", "Ty", "Tz"]
                    node = handle.create_dataset("labels/data", data=np.array([[r[c] for c in columns] for r in mine]))
                    node.attrs["columns"] = columns
    elif labels != "none":
        raise ValueError(f"unknown labels kind {labels!r}")


def write_json(path: Path, data: object) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data))
