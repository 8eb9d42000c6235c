"""The project's own dataset format ("spacepose-seq/1", docs/datasets.md): writer and reader.

```
<root>/dataset.json            {"format": "spacepose-seq/1", "source", "units": "m", "quat_order": "xyzw",
                                "pose_convention", "image_size": [W, H], "fps", "num_keypoints", ...}
<root>/camera.json             {"Nu", "Nv", "cameraMatrix", "distCoeffs"}
<root>/points.json             {"keypoints": N x 3, "names", "mockup_scale_ratio"}
<root>/splits/<split>.txt      one sequence a line
<root>/<split>.csv             filename, sequence, frame, timestamp (s), Tx..Qw [, kp{i}_u, kp{i}_v, kp{i}_vis]
                               [, bbox_xmin, bbox_ymin, bbox_xmax, bbox_ymax]
<root>/images/<sequence>/<filename>
<root>/extras/<sequence>/...   optional (records.extras_path)
```

Every writer is atomic: a temporary file in the same folder, then ``os.replace``. Floats are written
with ``repr``, the shortest text that reads back to the same float64, so a write -> read round trip
is exact.
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np

from spacepose.atomic import atomic_write_text
from spacepose.data.records import (
    BBOX_COLUMNS,
    FORMAT_TAG,
    SPLITS,
    TABLE_COLUMNS,
    Camera,
    DataError,
    Dataset,
    Frame,
    Sequence,
    keypoint_columns,
)
from spacepose.data.table import (
    assign_splits,
    count_keypoint_columns,
    group_sequences,
    pool_sequences,
    read_camera_json,
    read_dataset_points,
    read_split_lists,
    read_table,
    resolve_split_lists,
    table_to_frames,
    write_json_atomic,
)

UNITS = "m"
QUAT_ORDER = "xyzw"
POSE_CONVENTION = "p_cam = R(q) p_body + t"


# --------------------------------------------------------------------------------------------------
# Writer


def write_camera_json(path: Path, camera: Camera) -> None:
    """camera -> ``{"Nu": W, "Nv": H, "cameraMatrix": 3x3, "distCoeffs": [...]}`` (atomic)."""
    write_json_atomic(
        path,
        {
            "Nu": int(camera.width),
            "Nv": int(camera.height),
            "cameraMatrix": np.asarray(camera.K, dtype=np.float64).tolist(),
            "distCoeffs": np.asarray(camera.dist, dtype=np.float64).ravel().tolist(),
        },
    )


def write_points_json(
    path: Path, keypoints_3d: np.ndarray, names: list[str], mockup_scale_ratio: float = 1.0
) -> None:
    """Body-frame keypoints (N, 3) in metres -> points.json (atomic).

    The file stores ``keypoints_3d / mockup_scale_ratio``, the "multiply" convention
    (``table.read_points_json``'s default: metres = keypoints * ratio), so reading it back gives
    ``keypoints_3d`` again.
    """
    points = np.asarray(keypoints_3d, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"keypoints_3d must be (N, 3), got {points.shape}")
    if len(names) != len(points):
        raise ValueError(f"{len(points)} keypoints but {len(names)} names")
    if not mockup_scale_ratio > 0:
        raise ValueError(f"mockup_scale_ratio must be positive, got {mockup_scale_ratio}")
    write_json_atomic(
        path,
        {
            "keypoints": (points / mockup_scale_ratio).tolist(),
            "names": [str(n) for n in names],
            "mockup_scale_ratio": float(mockup_scale_ratio),
        },
    )


def write_table_csv(path: Path, frames: list[Frame], num_keypoints: int) -> None:
    """Frames -> the neutral label table (atomic).

    Columns: TABLE_COLUMNS (filename = image file name, frame = ``Frame.index``, timestamp in
    seconds), then ``keypoint_columns(num_keypoints)`` when any frame has keypoints (vis as 0/1), then
    BBOX_COLUMNS when any frame has a box. A label a frame lacks is written as empty cells.
    """
    with_kp = any(f.keypoints_2d is not None for f in frames)
    with_box = any(f.bbox is not None for f in frames)
    header = list(TABLE_COLUMNS)
    if with_kp:
        header += keypoint_columns(num_keypoints)
    if with_box:
        header += list(BBOX_COLUMNS)
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(header)
    for frame in frames:
        writer.writerow(_table_row(frame, num_keypoints, with_kp, with_box))
    atomic_write_text(path, buffer.getvalue())


def _num(x: float) -> str:
    # repr is the shortest string that parses back to the same float64.
    return repr(float(x))


def _table_row(frame: Frame, num_keypoints: int, with_kp: bool, with_box: bool) -> list[str]:
    row = [frame.image_path.name, frame.sequence, str(int(frame.index)), _num(frame.timestamp)]
    if frame.has_pose:
        t = np.asarray(frame.t, dtype=np.float64).reshape(3)
        q = np.asarray(frame.q, dtype=np.float64).reshape(4)
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(q)) and np.linalg.norm(q) > 0):
            raise ValueError(f"{frame.image_path.name}: pose must be finite with a non-zero quaternion")
        row += [_num(v) for v in t] + [_num(v) for v in q]
    else:
        row += [""] * 7
    if with_kp:
        if frame.keypoints_2d is None:
            row += [""] * (3 * num_keypoints)
        else:
            kp = np.asarray(frame.keypoints_2d, dtype=np.float64)
            if kp.shape != (num_keypoints, 2) or not np.all(np.isfinite(kp)):
                raise ValueError(
                    f"{frame.image_path.name}: keypoints_2d must be finite ({num_keypoints}, 2), got {kp.shape}"
                    " (write a keypoint outside the image at its projected position, with vis 0)"
                )
            vis = np.ones(num_keypoints, bool) if frame.visibility is None else np.asarray(frame.visibility, bool)
            for (u, v), visible in zip(kp, vis):
                row += [_num(u), _num(v), "1" if visible else "0"]
    if with_box:
        row += [""] * 4 if frame.bbox is None else [_num(v) for v in np.asarray(frame.bbox).reshape(4)]
    return row


def write_dataset_json(path: Path, info: dict) -> None:
    """``info`` plus the format's facts (format tag, units, quaternion order, pose convention) ->
    dataset.json (atomic). Raises ValueError if ``info`` contradicts one of those facts."""
    facts = {"format": FORMAT_TAG, "units": UNITS, "quat_order": QUAT_ORDER, "pose_convention": POSE_CONVENTION}
    for key, value in facts.items():
        if key in info and info[key] != value:
            raise ValueError(f"dataset.json: '{key}' must be {value!r}, got {info[key]!r}")
    write_json_atomic(path, {**facts, **info})


def write_split_lists(root: Path, splits: dict[str, list[str]]) -> None:
    """``root/splits/<split>.txt``, one sequence a line (atomic per file)."""
    for split, names in splits.items():
        bad = [n for n in names if not n or any(c.isspace() for c in n)]
        if not split or bad:
            raise ValueError(f"split {split!r}: empty or whitespace-containing names {bad}")
        atomic_write_text(Path(root) / "splits" / f"{split}.txt", "".join(f"{n}\n" for n in names))


# --------------------------------------------------------------------------------------------------
# Reader


def read_dataset_json(root: Path) -> dict:
    """``root/dataset.json`` as a dict; DataError unless it carries this format's tag."""
    path = Path(root) / "dataset.json"
    if not path.is_file():
        raise DataError(f"{path}: not found (a neutral dataset has a dataset.json with format {FORMAT_TAG!r})")
    try:
        info = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DataError(f"{path}: cannot read JSON: {exc}") from None
    if not isinstance(info, dict) or info.get("format") != FORMAT_TAG:
        found = info.get("format") if isinstance(info, dict) else None
        raise DataError(f"{path}: key 'format' must be {FORMAT_TAG!r}, got {found!r}")
    fps = info.get("fps", 10.0)
    if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not fps > 0:
        raise DataError(f"{path}: key 'fps' must be a positive number, got {fps!r}")
    return info


def read_neutral(
    root: Path,
    camera: Path | Camera | None = None,
    points: Path | None = None,
    splits: Path | dict[str, list[str]] | None = None,
    mockup_scale: str = "multiply",
) -> Dataset:
    """Read a neutral dataset folder into records.

    camera / points: override ``root/camera.json`` / ``root/points.json``. The splits are the tables
    ``root/<split>.csv``; where ``root/splits/<split>.txt`` exists its sequences must be exactly the
    table's. ``splits`` (a folder of lists or a dict) instead regroups the sequences of all tables.
    Unlabelled rows (empty pose cells) give frames with q = t = None.
    """
    root = Path(root)
    info = read_dataset_json(root)
    fps = float(info.get("fps", 10.0))
    cam = camera if isinstance(camera, Camera) else read_camera_json(Path(camera or root / "camera.json"))
    keypoints_3d, names, ratio = read_dataset_points(Path(points or root / "points.json"), mockup_scale)

    listed = read_split_lists(root / "splits") if (root / "splits").is_dir() else {}
    split_names = list(listed) + [s for s in SPLITS if s not in listed and (root / f"{s}.csv").is_file()]
    if not split_names:
        raise DataError(f"{root}: no label table found; expected {', '.join(s + '.csv' for s in SPLITS)}")
    per_table = {}
    for split in split_names:
        per_table[split] = _read_split_table(root, split, fps, len(keypoints_3d))

    if splits is not None:
        pooled = pool_sequences(per_table, root)
        result = assign_splits(pooled, resolve_split_lists(splits, root / "splits"), root)
    else:
        result = {}
        for split, sequences in per_table.items():
            if split in listed:
                _check_listed(root, split, sequences, listed[split])
                result[split] = [sequences[name] for name in listed[split]]  # the list's order
            else:
                result[split] = list(sequences.values())
    if (root / "points").is_dir() and points is None:
        _read_sequence_points(root / "points", result, names, mockup_scale)
    extras = root / "extras"
    return Dataset(
        root=root.resolve(),
        source=str(info.get("source", "spacepose")),
        camera=cam,
        keypoints_3d=keypoints_3d,
        keypoint_names=names,
        splits=result,
        extras_root=extras.resolve() if extras.is_dir() else None,
        fps=fps,
        mockup_scale_ratio=ratio,
        mockup_scale=mockup_scale,
    )


def _read_sequence_points(folder: Path, splits: dict[str, list[Sequence]], names: list[str], mockup_scale: str) -> None:
    """Give every sequence with a ``folder/<sequence>.json`` its own keypoints (a fleet); DataError
    naming the file when its keypoints are not points.json's by name and count."""
    for sequences in splits.values():
        for sequence in sequences:
            path = folder / f"{sequence.name}.json"
            if not path.is_file():
                continue
            own, own_names, _ = read_dataset_points(path, mockup_scale)
            if own_names != names:
                raise DataError(f"{path}: keypoints {own_names}; expected points.json's {names} (same names, same order)")
            sequence.keypoints_3d = own


def _read_split_table(root: Path, split: str, fps: float, num_keypoints: int) -> dict[str, Sequence]:
    path = root / f"{split}.csv"
    if not path.is_file():
        raise DataError(f"{path}: label table of split '{split}' not found")
    table = read_table(path)
    table.require(TABLE_COLUMNS[:3])
    found = count_keypoint_columns(table)
    if found and found != num_keypoints:
        raise DataError(f"{path}: {found} keypoint column triples but points.json has {num_keypoints} keypoints")
    if table.num_rows == 0:
        raise DataError(f"{path}: split '{split}' has no frames")
    frames = table_to_frames(table, root / "images", fps=fps, require_pose=False)
    return group_sequences(frames, path)


def _check_listed(root: Path, split: str, sequences: dict[str, Sequence], names: list[str]) -> None:
    list_path = root / "splits" / f"{split}.txt"
    absent = [n for n in names if n not in sequences]
    if absent:
        raise DataError(f"{list_path}: sequence(s) {', '.join(absent)} listed but {split}.csv has no frames of them")
    unlisted = [n for n in sequences if n not in names]
    if unlisted:
        raise DataError(f"{root / f'{split}.csv'}: sequence(s) {', '.join(unlisted)} not listed in {list_path}")
