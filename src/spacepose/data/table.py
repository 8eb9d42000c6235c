"""Files shared by every dataset format: label tables, camera and keypoint files, split lists.

A label table is read into a ``LabelTable``: named columns of raw cells, whatever the file type.

- CSV (``.csv``): a header row, then one row per frame; columns are found by name, their order and
  any extra columns don't matter.
- JSON (``.json``): a list of records (``[{"filename": ..., "Tx": ...}, ...]``) or a dict of
  equally long columns (``{"filename": [...], "Tx": [...], ...}``).
- HDF5 (``.h5``, ``.hdf5``): the dataset ``/labels/data`` (SPADES), either a structured (compound)
  array whose field names are the columns, or a plain 2-D numeric array whose column names come from
  its ``columns`` attribute (or ``column_names`` / ``names``), else ``HDF5_DEFAULT_COLUMNS``.

``table_to_frames`` turns a table into ``Frame`` records the same way for every format: columns by
name, frame order from ``frame`` or from the number in the file name (never from row order). Rows are
numbered from 1, counting data rows only (the CSV header is not a row).

Every error a user's file can cause is a ``DataError`` naming the file, and the row and column where
one is at fault.
"""

from __future__ import annotations

import csv
import json
import math
import os
import re
import struct
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from spacepose.atomic import atomic_write_text
from spacepose.data.records import (
    BBOX_COLUMNS,
    MOCKUP_SCALES,
    POSE_COLUMNS,
    Camera,
    DataError,
    Frame,
    Sequence,
    metric_keypoints,
)

HDF5_LABELS_KEY = "labels/data"
# Column order assumed for a plain 2-D HDF5 label array that names no columns: SPADES's label columns
# without the file name. Row i then describes the i-th image of the sequence in frame-number order.
HDF5_DEFAULT_COLUMNS = ("Tx", "Ty", "Tz", "Qx", "Qy", "Qz", "Qw", "timestamp")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
_MISSING_SHOWN = 5  # how many missing image files an error message lists


# --------------------------------------------------------------------------------------------------
# Atomic writes


def write_json_atomic(path: Path, data: object) -> None:
    """Write ``data`` as indented JSON, atomically."""
    atomic_write_text(path, json.dumps(data, indent=2) + "\n")


# --------------------------------------------------------------------------------------------------
# Label tables


@dataclass
class LabelTable:
    """Named columns of one label file.

    path: the file (for messages); columns: column name -> list of raw cells (str from CSV, numbers,
    str or None from JSON, numbers or str from HDF5), all of length ``num_rows``; ``sequence``: the
    sequence this file belongs to when the file is per sequence (SPADES HDF5), else None.
    """

    path: Path
    columns: dict[str, list]
    num_rows: int
    sequence: str | None = None

    def has(self, *names: str) -> bool:
        return all(n in self.columns for n in names)

    def require(self, names: Iterable[str]) -> None:
        """Raise DataError naming the missing columns and the ones found."""
        missing = [n for n in names if n not in self.columns]
        if missing:
            raise DataError(
                f"{self.path}: missing column(s) {', '.join(missing)}; "
                f"found: {', '.join(self.columns) or 'none'}"
            )

    def strings(self, name: str) -> list[str]:
        """Column ``name`` as stripped strings (bytes decoded as UTF-8)."""
        self.require([name])
        out = []
        for cell in self.columns[name]:
            if isinstance(cell, bytes):
                cell = cell.decode("utf-8")
            out.append("" if cell is None else str(cell).strip())
        return out

    def floats(self, name: str, allow_empty: bool = False) -> np.ndarray:
        """Column ``name`` as float64 (num_rows,). Empty cells are NaN where ``allow_empty``.

        A cell that is not a number raises DataError with the file, the 1-based row and the column.
        """
        self.require([name])
        cells = self.columns[name]
        try:
            # Fast path: NumPy parses a list of number strings or numbers in C.
            values = np.asarray(cells, dtype=np.float64)
            if values.shape == (self.num_rows,):
                return values
        except (TypeError, ValueError):
            pass
        values = np.empty(self.num_rows, dtype=np.float64)
        for row, cell in enumerate(cells, start=1):
            values[row - 1] = self._parse_float(cell, row, name, allow_empty)
        return values

    def _parse_float(self, cell: object, row: int, name: str, allow_empty: bool) -> float:
        if isinstance(cell, bytes):
            cell = cell.decode("utf-8")
        if cell is None or (isinstance(cell, str) and cell.strip() == ""):
            if allow_empty:
                return math.nan
            raise DataError(f"{self.path}: row {row}, column {name}: empty cell, expected a number")
        if isinstance(cell, bool):
            raise DataError(f"{self.path}: row {row}, column {name}: {cell!r} is not a number")
        try:
            return float(cell)
        except (TypeError, ValueError):
            raise DataError(f"{self.path}: row {row}, column {name}: {cell!r} is not a number") from None


def read_table(path: Path) -> LabelTable:
    """Read a CSV, JSON or HDF5 label table (see the module docstring); DataError on a bad file."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: label file not found")
    suffix = path.suffix.lower()
    if suffix == ".csv":
        return _read_csv(path)
    if suffix == ".json":
        return _read_json_table(path)
    if suffix in (".h5", ".hdf5"):
        return _read_hdf5(path)
    raise DataError(f"{path}: unknown label file type '{suffix}'; expected .csv, .json, .h5 or .hdf5")


def _read_csv(path: Path) -> LabelTable:
    try:
        with open(path, newline="", encoding="utf-8-sig") as handle:
            rows = list(csv.reader(handle))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise DataError(f"{path}: cannot read CSV: {exc}") from None
    if not rows:
        raise DataError(f"{path}: empty CSV file, expected a header row")
    header = [h.strip() for h in rows[0]]
    duplicates = sorted({h for h in header if header.count(h) > 1})
    if duplicates:
        raise DataError(f"{path}: duplicate column(s) {', '.join(duplicates)} in the header")
    body = [r for r in rows[1:] if any(cell.strip() for cell in r)]  # blank lines are not rows
    for row, cells in enumerate(body, start=1):
        if len(cells) != len(header):
            raise DataError(f"{path}: row {row}: {len(cells)} cells, the header has {len(header)}")
    columns = {name: [r[i] for r in body] for i, name in enumerate(header)}
    return LabelTable(path, columns, len(body))


def _read_json_table(path: Path) -> LabelTable:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DataError(f"{path}: cannot read JSON: {exc}") from None
    if isinstance(data, list):
        names: list[str] = []
        for row, record in enumerate(data, start=1):
            if not isinstance(record, dict):
                raise DataError(f"{path}: row {row}: expected an object of column values, got {record!r}")
            names += [k for k in record if k not in names]
        # A key absent from a record is an empty cell, as in a CSV.
        columns = {n: [record.get(n) for record in data] for n in names}
        return LabelTable(path, columns, len(data))
    if isinstance(data, dict) and data and all(isinstance(v, list) for v in data.values()):
        lengths = {k: len(v) for k, v in data.items()}
        if len(set(lengths.values())) != 1:
            raise DataError(f"{path}: columns have different lengths: {lengths}")
        return LabelTable(path, dict(data), next(iter(lengths.values())))
    raise DataError(f"{path}: expected a list of records or a dict of equally long column lists")


def _read_hdf5(path: Path) -> LabelTable:
    import h5py  # only SPADES's HDF5 labels need it

    try:
        with h5py.File(path, "r") as handle:
            if HDF5_LABELS_KEY not in handle:
                raise DataError(f"{path}: no dataset /{HDF5_LABELS_KEY}; found: {', '.join(handle) or 'none'}")
            node = handle[HDF5_LABELS_KEY]
            data = node[()]
            attrs = {k: node.attrs[k] for k in node.attrs}
    except OSError as exc:
        raise DataError(f"{path}: cannot read HDF5: {exc}") from None
    if data.dtype.names:
        columns = {name: data[name].tolist() for name in data.dtype.names}
        return LabelTable(path, columns, len(data), sequence=path.stem)
    if data.ndim != 2:
        raise DataError(f"{path}: /{HDF5_LABELS_KEY} has shape {data.shape}; expected a structured or 2-D array")
    names = _hdf5_column_names(path, attrs, data.shape[1])
    columns = {name: data[:, i].tolist() for i, name in enumerate(names)}
    return LabelTable(path, columns, data.shape[0], sequence=path.stem)


def _hdf5_column_names(path: Path, attrs: dict, width: int) -> list[str]:
    for key in ("columns", "column_names", "names"):
        if key in attrs:
            raw = attrs[key]
            if isinstance(raw, (str, bytes)):
                raw = raw.decode() if isinstance(raw, bytes) else raw
                raw = [s.strip() for s in raw.split(",")]
            names = [n.decode() if isinstance(n, bytes) else str(n) for n in np.asarray(raw).ravel()]
            if len(names) != width:
                raise DataError(f"{path}: attribute '{key}' names {len(names)} columns, the array has {width}")
            return names
    if width != len(HDF5_DEFAULT_COLUMNS):
        raise DataError(
            f"{path}: /{HDF5_LABELS_KEY} is a plain array with {width} columns and no 'columns' attribute; "
            f"expected {len(HDF5_DEFAULT_COLUMNS)} columns ({', '.join(HDF5_DEFAULT_COLUMNS)})"
        )
    return list(HDF5_DEFAULT_COLUMNS)


# --------------------------------------------------------------------------------------------------
# Frame numbers and sequence names from file names

_FRAME_NUMBER = re.compile(r"(\d+)")
_SPADES_NAME = re.compile(r"^img(\d+)_([A-Za-z]+\d+)$")


def frame_number_from_filename(filename: str) -> int | None:
    """The frame number in an image file name, or None when it has no digits.

    SPADES / SPARK names ``img<frame>_<sequence>``: the number after ``img``
    (``img002_RT001.jpg`` -> 2, ``img0031_GT004.png`` -> 31). Any other name: the last run of digits
    in the stem (``000123.png`` -> 123, ``GT004_frame0031.png`` -> 31).
    """
    stem = Path(filename).stem
    match = _SPADES_NAME.match(stem)
    if match:
        return int(match.group(1))
    runs = _FRAME_NUMBER.findall(stem)
    return int(runs[-1]) if runs else None


def sequence_from_filename(filename: str) -> str | None:
    """``img002_RT001.png`` -> ``RT001``; None when the name doesn't follow that pattern."""
    match = _SPADES_NAME.match(Path(filename).stem)
    return match.group(2) if match else None


# --------------------------------------------------------------------------------------------------
# Table -> frames


class _FolderListing:
    """Cached directory listings, so checking 180k image files costs one listdir per sequence."""

    def __init__(self) -> None:
        self._names: dict[Path, frozenset[str]] = {}

    def contains(self, folder: Path, name: str) -> bool:
        if folder not in self._names:
            try:
                self._names[folder] = frozenset(os.listdir(folder))
            except OSError:
                self._names[folder] = frozenset()
        return name in self._names[folder]


def count_keypoint_columns(table: LabelTable) -> int:
    """Number N of consecutive keypoint column triples kp0_u, kp0_v, kp0_vis ... kp{N-1}_vis."""
    n = 0
    while table.has(f"kp{n}_u", f"kp{n}_v"):
        n += 1
    return n


def table_to_frames(
    table: LabelTable,
    images_root: Path,
    *,
    fps: float,
    timestamp_unit: float = 1.0,
    sequence: str | None = None,
    require_pose: bool = True,
    filenames: list[str] | None = None,
) -> list[Frame]:
    """Frames described by ``table``, with images at ``images_root/<sequence>/<filename>``.

    Columns, by name: ``filename`` (required unless ``filenames`` gives one per row), ``sequence``
    (else ``table.sequence``, then the argument, then ``img###_<seq>`` in the file name), ``frame``
    (else the number in the file name), ``timestamp`` (times ``timestamp_unit`` gives seconds; else
    frame / fps), the pose ``Tx..Qw`` (required when ``require_pose``; a row with all seven cells
    empty is unlabelled), 2D keypoints as ``kp{i}_u, kp{i}_v[, kp{i}_vis]`` columns or one COCO-style
    ``keypoints`` column (``coco_keypoints``), and ``bbox_*`` (optional; empty cells give None).
    Quaternions are kept as stored (consumers normalise; validate-data reports their norms).

    Raises DataError naming the file and row for a bad number, a NaN or zero quaternion, a partial
    pose, or a duplicate file name or frame number in a sequence. Whether the image files exist is
    ``require_images``'s check (the readers run it on the splits asked for).
    """
    n = table.num_rows
    if filenames is None:
        names = table.strings("filename")
    else:
        if len(filenames) != n:
            raise DataError(f"{table.path}: {n} label rows but {len(filenames)} images in the sequence")
        names = list(filenames)
    sequences = _sequence_column(table, names, sequence)
    numbers = _frame_numbers(table, names)
    if table.has("timestamp"):
        timestamps = table.floats("timestamp", allow_empty=True) * timestamp_unit
    else:
        timestamps = np.full(n, np.nan)
    poses = _pose_columns(table, require_pose)
    keypoints = _stored_keypoints(table)
    boxes = _bbox_columns(table) if table.has(*BBOX_COLUMNS) else None

    _check_unique(table, sequences, names, "file name")
    _check_unique(table, sequences, [str(k) for k in numbers], "frame number")
    stamps = np.where(np.isfinite(timestamps), timestamps, np.asarray(numbers, dtype=np.float64) / fps).tolist()
    frames = []
    for i, path in enumerate(_image_paths(table, Path(images_root), sequences, names)):
        q, t = (None, None) if poses is None else poses[i]
        kp, vis = (None, None) if keypoints is None else keypoints[i]
        box = None if boxes is None else boxes[i]
        frames.append(Frame(path, sequences[i], numbers[i], stamps[i], q, t, kp, vis, box, (table.path, i + 1)))
    return frames


def _image_paths(table: LabelTable, images_root: Path, sequences: list[str], names: list[str]) -> list[Path]:
    """``images_root/<sequence>/<filename>`` of every row (their existence: ``require_images``)."""
    # Resolve each sequence folder once: resolving 180k image paths one by one costs seconds.
    folders = {name: images_root.resolve() / name for name in set(sequences)}
    return [folders[sequence] / name for sequence, name in zip(sequences, names)]


def require_images(frames: list[Frame]) -> None:
    """DataError naming the label file and rows of the frames whose image file is missing (the
    first label file with any; one directory listing per folder)."""
    listing = _FolderListing()
    missing: dict[Path, list[tuple[int, Path]]] = {}
    for frame in frames:
        if not listing.contains(frame.image_path.parent, frame.image_path.name):
            label, row = frame.label_row if frame.label_row is not None else (frame.image_path.parent, 0)
            missing.setdefault(label, []).append((row, frame.image_path))
    for label, rows in missing.items():
        shown = "; ".join(f"row {r}: {p}" for r, p in rows[:_MISSING_SHOWN])
        more = f" (and {len(rows) - _MISSING_SHOWN} more)" if len(rows) > _MISSING_SHOWN else ""
        raise DataError(f"{label}: {len(rows)} image file(s) listed but missing: {shown}{more}")


def _sequence_column(table: LabelTable, names: list[str], sequence: str | None) -> list[str]:
    if table.has("sequence"):
        values = table.strings("sequence")
    else:
        fallback = table.sequence or sequence
        values = [fallback or sequence_from_filename(name) or "" for name in names]
    for row, value in enumerate(values, start=1):
        if not value:
            raise DataError(
                f"{table.path}: row {row}: no sequence (no 'sequence' column and the file name "
                f"{names[row - 1]!r} is not img###_<sequence>.*)"
            )
    return values


def _frame_numbers(table: LabelTable, names: list[str]) -> list[int]:
    if table.has("frame"):
        values = table.floats("frame")
        for row, value in enumerate(values, start=1):
            if not float(value).is_integer() or value < 0:
                raise DataError(f"{table.path}: row {row}, column frame: {value!r} is not a frame number")
        return [int(v) for v in values]
    numbers = []
    for row, name in enumerate(names, start=1):
        number = frame_number_from_filename(name)
        if number is None:
            raise DataError(
                f"{table.path}: row {row}: no 'frame' column and no frame number in the file name {name!r}"
            )
        numbers.append(number)
    return numbers


def _first_bad_row(bad: np.ndarray) -> int:
    """1-based number of the first True row of a (rows,) mask."""
    return int(np.flatnonzero(bad)[0]) + 1


def _pose_columns(table: LabelTable, require: bool) -> list | None:
    """Per row (q (4,), t (3,)) or (None, None) for an unlabelled row; None without pose columns."""
    if not table.has(*POSE_COLUMNS):
        if require or any(table.has(c) for c in POSE_COLUMNS):
            table.require(POSE_COLUMNS)
        return None
    values = np.stack([table.floats(c, allow_empty=not require) for c in POSE_COLUMNS], axis=1)
    finite = np.isfinite(values)
    labelled = finite.any(axis=1) if not require else np.ones(len(values), bool)
    partial = labelled & ~finite.all(axis=1)
    if partial.any():
        row = _first_bad_row(partial)
        bad = [c for c, ok in zip(POSE_COLUMNS, finite[row - 1]) if not ok]
        raise DataError(f"{table.path}: row {row}: pose column(s) {', '.join(bad)} empty or NaN")
    zero = labelled & (np.linalg.norm(np.nan_to_num(values[:, 3:7]), axis=1) < 1e-12)
    if zero.any():
        raise DataError(f"{table.path}: row {_first_bad_row(zero)}: zero quaternion (Qx, Qy, Qz, Qw)")
    q, t = values[:, 3:7].copy(), values[:, :3].copy()
    return [(q[i], t[i]) if labelled[i] else (None, None) for i in range(len(values))]


def _stored_keypoints(table: LabelTable) -> list | None:
    """Per row (keypoints (N, 2), visibility (N,)) or (None, None), from ``kp{i}_*`` columns or a
    COCO-style ``keypoints`` column; None when the table stores no 2D keypoints."""
    num_kp = count_keypoint_columns(table)
    if num_kp and table.has("keypoints"):
        raise DataError(f"{table.path}: both kp{{i}}_u/kp{{i}}_v columns and a 'keypoints' column; keep one")
    if num_kp:
        return _keypoint_columns(table, num_kp)
    if table.has("keypoints"):
        return coco_keypoints(table)
    return None


def coco_keypoints(table: LabelTable) -> list:
    """The ``keypoints`` column as COCO stores keypoints: per row a flat list [u0, v0, v0_flag, u1,
    ...] (a JSON list, or its text in a CSV cell) of image px and COCO's flags (0 not labelled,
    1 labelled but not visible, 2 visible). Per row (keypoints (N, 2) float64 with NaN where the
    flag is 0, visibility (N,) bool: flag 2), or (None, None) for an empty cell. DataError naming
    the file and row when a cell is not 3N numbers or rows disagree on N."""
    rows: list = []
    count = None
    for row, cell in enumerate(table.columns["keypoints"], start=1):
        values = _coco_cell(table.path, row, cell)
        if values is None:
            rows.append((None, None))
            continue
        if count is not None and len(values) != count:
            raise DataError(f"{table.path}: row {row}, column keypoints: {len(values) // 3} keypoints, "
                            f"earlier rows have {count // 3}")
        count = len(values)
        triples = values.reshape(-1, 3)
        uv = triples[:, :2].copy()
        uv[triples[:, 2] == 0] = np.nan
        rows.append((uv, triples[:, 2] == 2))
    return rows


def _coco_cell(path: Path, row: int, cell: object) -> np.ndarray | None:
    """One COCO keypoints cell -> (3N,) float64, None when empty; DataError otherwise."""
    if cell is None or (isinstance(cell, str) and not cell.strip()):
        return None
    if isinstance(cell, str):
        try:
            cell = json.loads(cell)
        except json.JSONDecodeError:
            raise DataError(f"{path}: row {row}, column keypoints: expected a list [u, v, flag, ...], got {cell!r}") from None
    try:
        values = np.asarray(cell, dtype=np.float64).ravel()
    except (TypeError, ValueError):
        raise DataError(f"{path}: row {row}, column keypoints: expected numbers [u, v, flag, ...]") from None
    if values.size == 0 or values.size % 3 or not np.all(np.isfinite(values)):
        raise DataError(f"{path}: row {row}, column keypoints: {values.size} values; expected 3 finite "
                        "numbers (u, v, flag) per keypoint")
    if not np.all(np.isin(values[2::3], (0.0, 1.0, 2.0))):
        raise DataError(f"{path}: row {row}, column keypoints: flags must be 0, 1 or 2 (COCO's)")
    return values


def _keypoint_columns(table: LabelTable, num_kp: int) -> list:
    """Per row (keypoints (N, 2), visibility (N,) bool) or (None, None) when all cells are empty."""
    u = np.stack([table.floats(f"kp{i}_u", allow_empty=True) for i in range(num_kp)], axis=1)
    v = np.stack([table.floats(f"kp{i}_v", allow_empty=True) for i in range(num_kp)], axis=1)
    if table.has(*(f"kp{i}_vis" for i in range(num_kp))):
        vis = np.stack([table.floats(f"kp{i}_vis", allow_empty=True) for i in range(num_kp)], axis=1)
    else:
        vis = np.ones_like(u)
    uv = np.stack([u, v], axis=2)  # (rows, N, 2)
    finite = np.isfinite(uv).reshape(len(uv), -1)
    present = finite.any(axis=1)
    partial = present & ~finite.all(axis=1)
    if partial.any():
        raise DataError(f"{table.path}: row {_first_bad_row(partial)}: some keypoint cells are empty; fill all or none")
    visible = np.nan_to_num(vis, nan=1.0) > 0.5  # an empty vis cell means visible
    return [(uv[i], visible[i]) if present[i] else (None, None) for i in range(len(uv))]


def _bbox_columns(table: LabelTable) -> list:
    boxes = np.stack([table.floats(c, allow_empty=True) for c in BBOX_COLUMNS], axis=1)
    finite = np.isfinite(boxes)
    present = finite.any(axis=1)
    partial = present & ~finite.all(axis=1)
    if partial.any():
        raise DataError(f"{table.path}: row {_first_bad_row(partial)}: some bbox cells are empty; fill all or none")
    inverted = present & ((boxes[:, 2] < boxes[:, 0]) | (boxes[:, 3] < boxes[:, 1]))
    if inverted.any():
        raise DataError(f"{table.path}: row {_first_bad_row(inverted)}: bbox has xmax < xmin or ymax < ymin")
    return [boxes[i] if present[i] else None for i in range(len(boxes))]


def _check_unique(table: LabelTable, sequences: list[str], keys: list[str], what: str) -> None:
    seen: dict[tuple[str, str], int] = {}
    for row, key in enumerate(zip(sequences, keys), start=1):
        if key in seen:
            raise DataError(
                f"{table.path}: rows {seen[key]} and {row}: duplicate {what} {key[1]!r} in sequence {key[0]}"
            )
        seen[key] = row


def group_sequences(frames: Iterable[Frame], source: Path) -> dict[str, Sequence]:
    """Frames -> sequences by name (sorted by name, so row order never matters), each sorted by
    frame number.

    Raises DataError if two frames of one sequence share a frame number (e.g. across two tables).
    """
    groups: dict[str, list[Frame]] = {}
    for frame in frames:
        groups.setdefault(frame.sequence, []).append(frame)
    out = {}
    for name, members in sorted(groups.items()):
        members.sort(key=lambda f: f.index)
        for a, b in zip(members, members[1:]):
            if a.index == b.index:
                raise DataError(
                    f"{source}: sequence {name}: frames {a.image_path} and {b.image_path} share number {a.index}"
                )
        out[name] = Sequence(name, members)
    return out


# --------------------------------------------------------------------------------------------------
# Splits


def read_split_lists(folder: Path) -> dict[str, list[str]]:
    """``folder/<split>.txt`` files -> {split: [sequence, ...]}; one sequence a line.

    Blank lines and lines starting with '#' are ignored. Raises DataError for an empty list or a
    sequence listed twice; returns {} when the folder has no .txt file.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise DataError(f"{folder}: split-list folder not found")
    out = {}
    for path in sorted(folder.glob("*.txt")):
        names: list[str] = []
        for line_no, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
            name = line.strip()
            if not name or name.startswith("#"):
                continue
            if name in names:
                raise DataError(f"{path}: line {line_no}: sequence {name} listed twice")
            names.append(name)
        if not names:
            raise DataError(f"{path}: split '{path.stem}' lists no sequence")
        out[path.stem] = names
    return out


def assign_splits(
    sequences: dict[str, Sequence], lists: dict[str, list[str]], source: Path
) -> dict[str, list[Sequence]]:
    """Sequences per split following ``lists``; sequences no list names are left out.

    Raises DataError when a listed sequence has no frames or a sequence is in two splits.
    """
    owner: dict[str, str] = {}
    out = {}
    for split, names in lists.items():
        chosen = []
        for name in names:
            if name in owner:
                raise DataError(f"{source}: sequence {name} is in splits '{owner[name]}' and '{split}'")
            owner[name] = split
            if name not in sequences:
                raise DataError(f"{source}: split '{split}' lists sequence {name}, which has no frames")
            chosen.append(sequences[name])
        out[split] = chosen
    return out


def pool_sequences(per_split: dict[str, dict[str, Sequence]], source: Path) -> dict[str, Sequence]:
    """Merge per-split sequences into one dict; DataError if a sequence name is in two splits."""
    pooled: dict[str, Sequence] = {}
    owner: dict[str, str] = {}
    for split, sequences in per_split.items():
        for name, sequence in sequences.items():
            if name in pooled:
                raise DataError(f"{source}: sequence {name} has frames in both '{owner[name]}' and '{split}'")
            pooled[name], owner[name] = sequence, split
    return pooled


def resolve_split_lists(splits: Path | dict[str, list[str]] | None, default_folder: Path) -> dict[str, list[str]]:
    """The split lists to use: an explicit dict, a folder of lists, else ``default_folder`` if it
    exists, else {}."""
    if isinstance(splits, dict):
        for split, names in splits.items():
            if not names:
                raise DataError(f"splits argument: split '{split}' lists no sequence")
        return {k: list(v) for k, v in splits.items()}
    if splits is not None:
        return read_split_lists(Path(splits))
    if default_folder.is_dir():
        return read_split_lists(default_folder)
    return {}


# --------------------------------------------------------------------------------------------------
# Camera and keypoint files


def read_camera_json(path: Path, default_size: tuple[int, int] | None = None) -> Camera:
    """``{"Nu": W, "Nv": H, "cameraMatrix": 3x3, "distCoeffs": [...]}`` -> Camera.

    ``distCoeffs`` may be absent (no distortion). ``Nu``/``Nv`` may be absent when ``default_size``
    (W, H) is given (e.g. read from an image header).
    """
    path = Path(path)
    data = _read_json_object(path, "camera")
    if "cameraMatrix" not in data:
        raise DataError(f"{path}: missing key 'cameraMatrix' (3x3); found: {', '.join(data) or 'none'}")
    try:
        K = np.asarray(data["cameraMatrix"], dtype=np.float64)
        dist = np.asarray(data.get("distCoeffs", []), dtype=np.float64).ravel()
    except (TypeError, ValueError):
        raise DataError(f"{path}: cameraMatrix and distCoeffs must be numbers") from None
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise DataError(f"{path}: cameraMatrix must be a finite 3x3 matrix with fx, fy > 0, got {K.tolist()}")
    if dist.size not in (0, 4, 5, 8, 12, 14) or not np.all(np.isfinite(dist)):
        raise DataError(f"{path}: distCoeffs must be 0, 4, 5, 8, 12 or 14 finite numbers, got {dist.tolist()}")
    if "Nu" in data and "Nv" in data:
        width, height = data["Nu"], data["Nv"]
        if not all(isinstance(x, int) and not isinstance(x, bool) and x > 0 for x in (width, height)):
            raise DataError(f"{path}: Nu and Nv must be positive integers, got {width!r}, {height!r}")
    elif default_size is not None:
        width, height = default_size
    else:
        raise DataError(f"{path}: missing keys 'Nu' and 'Nv' (image width and height in pixels)")
    return Camera(K=K, dist=dist, width=int(width), height=int(height))


def read_points_json(path: Path, mockup_scale: str = "multiply") -> tuple[np.ndarray, list[str]]:
    """``{"keypoints": [[x, y, z], ...], "names": [...], "mockup_scale_ratio": r}`` -> (points, names).

    The points (N, 3) are returned in the translations' unit (metres): ``keypoints * r`` under
    ``mockup_scale`` "multiply" (what the public SPADES code implies: PnP on the file's keypoints,
    then the translation times r), ``keypoints / r`` under "divide" (docs/datasets.md). ``names``
    defaults to kp0, kp1, ...
    """
    keypoints, names, ratio = read_points_file(path)
    return metric_keypoints(keypoints, ratio, check_mockup_scale(mockup_scale, path)), names


def read_dataset_points(path: Path, mockup_scale: str) -> tuple[np.ndarray, list[str], float]:
    """What a reader needs of points.json: (metres (N, 3) under ``mockup_scale``, names, ratio)."""
    keypoints, names, ratio = read_points_file(path)
    return metric_keypoints(keypoints, ratio, check_mockup_scale(mockup_scale, path)), names, ratio


def check_mockup_scale(mockup_scale: str, path: Path) -> str:
    """``mockup_scale`` itself, or DataError naming the keypoint file when it is not a convention."""
    if mockup_scale not in MOCKUP_SCALES:
        raise DataError(f"{path}: mockup scale {mockup_scale!r}; expected one of {', '.join(MOCKUP_SCALES)}")
    return mockup_scale


def read_points_file(path: Path) -> tuple[np.ndarray, list[str], float]:
    """points.json as stored: (keypoints (N, 3) float64 as written, names, mockup_scale_ratio)."""
    path = Path(path)
    data = _read_json_object(path, "keypoint")
    if "keypoints" not in data:
        raise DataError(f"{path}: missing key 'keypoints' (N x 3); found: {', '.join(data) or 'none'}")
    try:
        points = np.asarray(data["keypoints"], dtype=np.float64)
    except (TypeError, ValueError):
        raise DataError(f"{path}: 'keypoints' must be an N x 3 list of numbers") from None
    if points.ndim != 2 or points.shape[1] != 3 or points.shape[0] == 0 or not np.all(np.isfinite(points)):
        raise DataError(
            f"{path}: 'keypoints' must be a non-empty N x 3 list of finite numbers, got shape {points.shape}"
        )
    ratio = data.get("mockup_scale_ratio", 1.0)
    if isinstance(ratio, bool) or not isinstance(ratio, (int, float)) or not ratio > 0 or not math.isfinite(ratio):
        raise DataError(f"{path}: 'mockup_scale_ratio' must be a positive number, got {ratio!r}")
    names = data.get("names", [f"kp{i}" for i in range(len(points))])
    if not isinstance(names, list) or len(names) != len(points) or not all(isinstance(n, str) for n in names):
        raise DataError(f"{path}: 'names' must be a list of {len(points)} strings, got {names!r}")
    return points, list(names), float(ratio)


def _read_json_object(path: Path, what: str) -> dict:
    if not path.is_file():
        raise DataError(f"{path}: {what} file not found")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DataError(f"{path}: cannot read JSON: {exc}") from None
    if not isinstance(data, dict):
        raise DataError(f"{path}: expected a JSON object")
    return data


# --------------------------------------------------------------------------------------------------
# Image headers


def read_image_size(path: Path) -> tuple[int, int]:
    """(width, height) of a PNG or JPEG from its header, without decoding the pixels.

    Raises DataError when the file is missing, truncated, or neither PNG nor JPEG.
    """
    path = Path(path)
    try:
        with open(path, "rb") as handle:
            head = handle.read(32)
            if head.startswith(b"\x89PNG\r\n\x1a\n"):
                if len(head) < 24 or head[12:16] != b"IHDR":
                    raise DataError(f"{path}: truncated PNG header")
                width, height = struct.unpack(">II", head[16:24])
                return int(width), int(height)
            if head.startswith(b"\xff\xd8"):
                handle.seek(2)
                return _jpeg_size(handle, path)
    except OSError as exc:
        raise DataError(f"{path}: cannot read image: {exc}") from None
    raise DataError(f"{path}: not a PNG or JPEG file")


# JPEG start-of-frame markers carry the size; C4 (Huffman table), C8 (reserved) and CC (arithmetic
# conditioning) share the range but are not frames.
_JPEG_SOF = set(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}


def _jpeg_size(handle, path: Path) -> tuple[int, int]:
    while True:
        byte = handle.read(1)
        if byte != b"\xff":
            raise DataError(f"{path}: corrupt or truncated JPEG (no frame header found)")
        while byte == b"\xff":  # a marker may be preceded by fill bytes
            byte = handle.read(1)
        if not byte:
            raise DataError(f"{path}: truncated JPEG (no frame header found)")
        marker = byte[0]
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:  # markers without a length
            continue
        length_bytes = handle.read(2)
        if len(length_bytes) < 2:
            raise DataError(f"{path}: truncated JPEG header")
        (length,) = struct.unpack(">H", length_bytes)
        if marker in _JPEG_SOF:
            frame = handle.read(5)
            if len(frame) < 5:
                raise DataError(f"{path}: truncated JPEG frame header")
            height, width = struct.unpack(">HH", frame[1:5])
            return int(width), int(height)
        if length < 2:
            raise DataError(f"{path}: corrupt JPEG segment length")
        handle.seek(length - 2, os.SEEK_CUR)


def list_images(folder: Path) -> list[Path]:
    """PNG/JPEG files directly in ``folder`` (any case of suffix), sorted by name."""
    return sorted(p for p in Path(folder).iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)


def scan_image_frames(images_root: Path, fps: float, folders: list[Path] | None = None) -> list[Frame]:
    """Unlabelled frames of every image in ``images_root/<sequence>/`` (or in ``folders``).

    The sequence is the folder name, the frame number comes from the file name, the timestamp is
    number / fps. DataError when a name has no number or no image is found.
    """
    images_root = Path(images_root)
    if folders is None:
        folders = sorted(p for p in images_root.iterdir() if p.is_dir())
    frames = []
    for folder in folders:
        for path in list_images(folder):
            number = frame_number_from_filename(path.name)
            if number is None:
                raise DataError(f"{path}: no frame number in the file name (frames are ordered by it)")
            frames.append(Frame(path.resolve(), folder.name, number, number / fps))
    if not frames:
        raise DataError(f"{images_root}: no PNG or JPEG image in any <sequence>/ folder")
    return frames
