"""``spacepose validate-data``: check a dataset folder and report what it holds.

Per split: sequences, frames per sequence (min / mean / max), the time between frames against the
frame numbers (``fps``; SPADES's timestamps are ticks of 100 µs, 1000 a frame at 10 Hz), labelled
frames, image sizes against the camera, quaternion norms before normalisation, the range of Tz, the
share of projected keypoints inside the image and, where 2D keypoints are stored, their agreement
with the projection of the 3D keypoints under the pose. For the dataset: which points.json
``mockup_scale`` convention fits (``spacepose.data.scale_check``).

Images: every file is stat'ed (exists, not empty); the headers of ``header_sample`` images are read
for their size; ``decode_sample`` images (or all, with ``decode_all``) are decoded with OpenCV, so a
corrupt file is found. Samples are spread evenly over each split, first and last frame included.

Exit status: 0 when no problem is found, 1 otherwise. A dataset the readers reject (a DataError) is
reported here as one problem line with exit status 1, not as the CLI's generic status 2, so that
``validate-data`` answers "is this folder usable?" with one status.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import cv2
import numpy as np

from spacepose.data.records import DataError, Dataset, Frame, Sequence
from spacepose.data.scale_check import compare_conventions, format_scale, scale_problem
from spacepose.data.table import read_image_size
from spacepose.geometry import project_points, transform_points

QUAT_NORM_TOLERANCE = 1e-3
KEYPOINT_TOLERANCE_PX = 1.0
MAX_LISTED = 10  # problems of one kind listed per split before "... and k more"
# A step between consecutive timestamps may differ from (frame numbers apart) / fps by this share.
TIMESTAMP_TOLERANCE = 0.05
SPADES_TICK_S = 1e-4  # SPADES's timestamp unit, for messages in the file's own numbers
# Units a timestamp column is often written in by mistake, as (step found / step expected, unit)
# when SPADES's ticks were expected: seconds, milliseconds, microseconds.
_TICK_MISREADINGS = ((1e-4, "seconds"), (1e-1, "milliseconds"), (1e2, "microseconds"))


@dataclass
class ValidationReport:
    """Result of ``validate_dataset``: ``problems`` (readable lines naming file and what is wrong;
    empty when clean) and ``summary`` (plain numbers per split, JSON-serialisable)."""

    problems: list[str] = field(default_factory=list)
    summary: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.problems


class _Problems:
    """Collects problems by kind, keeping the first MAX_LISTED of each and counting the rest."""

    def __init__(self) -> None:
        self.kinds: dict[str, list[str]] = {}
        self.counts: dict[str, int] = {}

    def add(self, kind: str, text: str) -> None:
        self.counts[kind] = self.counts.get(kind, 0) + 1
        items = self.kinds.setdefault(kind, [])
        if len(items) < MAX_LISTED:
            items.append(text)

    def lines(self) -> list[str]:
        out = []
        for kind, items in self.kinds.items():
            out += items
            if self.counts[kind] > len(items):
                out.append(f"... and {self.counts[kind] - len(items)} more: {kind}")
        return out


def _sample_indices(n: int, k: int) -> np.ndarray:
    """k indices spread evenly over range(n), first and last included (all when k >= n)."""
    if k >= n:
        return np.arange(n)
    if k <= 0:
        return np.zeros(0, dtype=int)
    return np.unique(np.linspace(0, n - 1, k).round().astype(int))


def _frame_name(frame: Frame) -> str:
    return f"{frame.sequence}/{frame.filename}"


def _check_images(
    frames: list[Frame], dataset: Dataset, decode_sample: int, header_sample: int, problems: _Problems
) -> dict:
    expected = (dataset.camera.width, dataset.camera.height)
    sizes: dict[str, int] = {}
    for frame in frames:
        try:
            if os.stat(frame.image_path).st_size == 0:
                problems.add("empty image file", f"{frame.image_path}: empty image file")
        except OSError:
            problems.add("missing image", f"{frame.image_path}: image file missing or unreadable")
    header_idx = _sample_indices(len(frames), header_sample)
    for i in header_idx:
        frame = frames[i]
        try:
            size = read_image_size(frame.image_path)
        except DataError as exc:
            problems.add("unreadable image header", str(exc))
            continue
        sizes[f"{size[0]}x{size[1]}"] = sizes.get(f"{size[0]}x{size[1]}", 0) + 1
        if size != expected:
            problems.add(
                "wrong image size",
                f"{frame.image_path}: image is {size[0]}x{size[1]}, camera says {expected[0]}x{expected[1]}",
            )
    decode_idx = _sample_indices(len(frames), decode_sample)
    for i in decode_idx:
        frame = frames[i]
        image = cv2.imread(str(frame.image_path), cv2.IMREAD_UNCHANGED)
        if image is None:
            problems.add("corrupt image", f"{frame.image_path}: cannot be decoded (corrupt or not an image)")
            continue
        if image.dtype != np.uint8 or (image.ndim == 3 and image.shape[2] not in (3, 4)):
            problems.add(
                "not 8-bit RGB", f"{frame.image_path}: {image.dtype} with shape {image.shape}, expected 8-bit RGB"
            )
        height, width = image.shape[:2]
        if (width, height) != expected and i not in header_idx:
            problems.add(
                "wrong image size",
                f"{frame.image_path}: image is {width}x{height}, camera says {expected[0]}x{expected[1]}",
            )
    return {"stat": len(frames), "headers_read": int(len(header_idx)), "decoded": int(len(decode_idx)), "sizes": sizes}


def _check_poses(frames: list[Frame], dataset: Dataset, problems: _Problems) -> dict:
    """Quaternion norms, Tz, keypoints inside the image and stored-vs-projected keypoints."""
    labelled = [f for f in frames if f.has_pose]
    if not labelled:
        return {"labelled_frames": 0}
    q = np.stack([np.asarray(f.q, dtype=np.float64) for f in labelled])
    t = np.stack([np.asarray(f.t, dtype=np.float64) for f in labelled])
    norms = np.linalg.norm(q, axis=1)
    for frame, norm in zip(labelled, norms):
        if abs(norm - 1.0) > QUAT_NORM_TOLERANCE:
            problems.add(
                "non-unit quaternion",
                f"{_frame_name(frame)}: quaternion norm {norm:.6f}, expected 1 ± {QUAT_NORM_TOLERANCE:g}",
            )
    for frame, tz in zip(labelled, t[:, 2]):
        if tz <= 0:
            problems.add(
                "target behind camera", f"{_frame_name(frame)}: Tz = {tz:.4g} m, the target must be in front (Tz > 0)"
            )

    cam = dataset.camera
    depth, uv = _projected(labelled, q, t, dataset)
    inside = (depth > 0) & (uv[..., 0] >= -0.5) & (uv[..., 0] <= cam.width - 0.5)
    inside &= (uv[..., 1] >= -0.5) & (uv[..., 1] <= cam.height - 0.5)
    summary = {
        "labelled_frames": len(labelled),
        "quat_norm": {"min": float(norms.min()), "max": float(norms.max())},
        "tz": {"min": float(t[:, 2].min()), "max": float(t[:, 2].max())},
        "keypoints_inside": float(inside.mean()),
    }
    summary.update(_check_stored_keypoints(labelled, uv, problems))
    return summary


def _projected(labelled: list[Frame], q: np.ndarray, t: np.ndarray, dataset: Dataset) -> tuple[np.ndarray, np.ndarray]:
    """Camera depth (F, N) and pixels (F, N, 2) of each frame's 3D keypoints (its sequence's own
    in a fleet) under its pose."""
    cam, own = dataset.camera, dataset.own_points()
    if not own:
        return transform_points(q, t, dataset.keypoints_3d)[..., 2], project_points(q, t, dataset.keypoints_3d, cam.K, cam.dist)
    points = [own.get(f.sequence, dataset.keypoints_3d) for f in labelled]
    depth = np.stack([transform_points(a, b, p)[..., 2] for a, b, p in zip(q, t, points)])
    uv = np.stack([project_points(a, b, p, cam.K, cam.dist) for a, b, p in zip(q, t, points)])
    return depth, uv


def _check_stored_keypoints(labelled: list[Frame], uv: np.ndarray, problems: _Problems) -> dict:
    stored = [(i, f) for i, f in enumerate(labelled) if f.keypoints_2d is not None]
    if not stored:
        return {}
    errors = []
    for i, frame in stored:
        kp = np.asarray(frame.keypoints_2d, dtype=np.float64)
        if kp.shape != uv[i].shape:
            problems.add(
                "keypoint count", f"{_frame_name(frame)}: {kp.shape[0]} stored keypoints, points.json has {uv.shape[1]}"
            )
            continue
        err = np.linalg.norm(kp - uv[i], axis=1)
        errors.append(err)
        if err.max() > KEYPOINT_TOLERANCE_PX:
            problems.add(
                "keypoints disagree with projection",
                f"{_frame_name(frame)}: stored 2D keypoints are up to {err.max():.3f} px from the projection of "
                f"points.json under the pose (tolerance {KEYPOINT_TOLERANCE_PX:g} px)",
            )
    if not errors:
        return {}
    all_errors = np.concatenate(errors)
    return {
        "keypoints_2d": {"frames": len(errors), "mean_px": float(all_errors.mean()), "max_px": float(all_errors.max())}
    }


def _check_sequences(sequences: list[Sequence], split: str, dataset: Dataset, problems: _Problems) -> dict:
    if not sequences:
        problems.add("empty split", f"split '{split}': no sequences")
        return {"sequences": 0, "frames": 0}
    lengths = np.array([len(s) for s in sequences])
    gaps = 0
    steps = []
    for seq in sequences:
        if not seq.frames:
            problems.add("empty sequence", f"split '{split}', sequence {seq.name}: no frames")
            continue
        index = np.array([f.index for f in seq.frames])
        gaps += int(np.sum(np.diff(index) - 1))
        steps.append(_check_timestamps(seq, dataset, problems))
    per_frame = np.concatenate(steps) if steps else np.zeros(0)
    return {
        "sequences": len(sequences),
        "frames": int(lengths.sum()),
        "frames_per_sequence": {"min": int(lengths.min()), "mean": float(lengths.mean()), "max": int(lengths.max())},
        "missing_frame_numbers": gaps,
        "seconds_per_frame": float(np.median(per_frame)) if per_frame.size else None,
    }


def _check_timestamps(seq: Sequence, dataset: Dataset, problems: _Problems) -> np.ndarray:
    """Seconds per frame number between consecutive frames of ``seq`` (its steps); a problem
    naming the label file, sequence and row where a step is not 1 / fps within
    TIMESTAMP_TOLERANCE, or where time does not increase with the frame number."""
    index = np.array([f.index for f in seq.frames], dtype=np.float64)
    stamps = np.array([f.timestamp for f in seq.frames], dtype=np.float64)
    steps = np.diff(stamps) / np.diff(index)
    expected = 1.0 / dataset.fps
    bad = np.flatnonzero(~(np.abs(steps - expected) <= TIMESTAMP_TOLERANCE * expected))
    if not bad.size:
        return steps
    frame, step = seq.frames[bad[0] + 1], steps[bad[0]]
    where = f"sequence {seq.name}"
    if frame.label_row:
        where = f"{frame.label_row[0]}: {where}, row {frame.label_row[1]}"
    count = f"{bad.size} of {steps.size} steps" if bad.size > 1 else "1 step"
    if not step > 0:
        text = "timestamps do not increase with the frame number"
    else:
        text = (f"{_step_text(step, dataset)} per frame, where {dataset.fps:g} Hz gives {_step_text(expected, dataset)}"
                f"{_unit_hint(step, dataset)}")
    problems.add("timestamps", f"{where} ({frame.filename}): {text} ({count} off)")
    return steps


def _step_text(seconds: float, dataset: Dataset) -> str:
    """A time step in the dataset's own timestamp units (SPADES: ticks of 100 µs)."""
    if dataset.source != "spades":
        return f"{seconds:.6g} s"
    return f"{seconds / SPADES_TICK_S:.6g} ticks of 100 us ({seconds:.6g} s)"


def _unit_hint(seconds: float, dataset: Dataset) -> str:
    """A guess at the unit a SPADES timestamp column was written in, when its step is off by the
    factor of a known unit; "" otherwise."""
    if dataset.source != "spades":
        return ""
    ratio = seconds * dataset.fps  # found step / expected step
    for factor, unit in _TICK_MISREADINGS:
        if abs(ratio / factor - 1.0) <= TIMESTAMP_TOLERANCE:
            return f": the column looks like {unit}, not ticks of 100 us"
    return ""


def validate_dataset(
    dataset: Dataset, decode_sample: int = 50, header_sample: int = 1000, decode_all: bool = False
) -> ValidationReport:
    """Check every split of ``dataset``; see the module docstring for what is checked.

    decode_sample / header_sample: images per split decoded / whose header is read (spread evenly);
    decode_all: decode and read the header of every image (slow on 180k frames).
    """
    problems = _Problems()
    cam = dataset.camera
    summary: dict = {
        "root": str(dataset.root),
        "source": dataset.source,
        "camera": {
            "width": cam.width,
            "height": cam.height,
            "fx": float(cam.K[0, 0]),
            "fy": float(cam.K[1, 1]),
            "cx": float(cam.K[0, 2]),
            "cy": float(cam.K[1, 2]),
            "distortion": [float(d) for d in np.asarray(cam.dist).ravel()],
        },
        "num_keypoints": dataset.num_keypoints,
        "splits": {},
    }
    for split, sequences in dataset.splits.items():
        frames = [f for s in sequences for f in s.frames]
        entry = _check_sequences(sequences, split, dataset, problems)
        if frames:
            n = len(frames)
            entry["images"] = _check_images(
                frames, dataset, n if decode_all else decode_sample, n if decode_all else header_sample, problems
            )
            entry.update(_check_poses(frames, dataset, problems))
        summary["splits"][split] = entry
    summary["keypoint_scale"] = compare_conventions(dataset)
    misfit = scale_problem(summary["keypoint_scale"])
    if misfit:
        problems.add("keypoint scale", misfit)
    return ValidationReport(problems=problems.lines(), summary=summary)


def format_report(report: ValidationReport) -> str:
    """The report as the text ``spacepose validate-data`` prints."""
    s = report.summary
    cam = s["camera"]
    dist = "none" if not any(cam["distortion"]) else f"{len(cam['distortion'])} coefficients"
    lines = [
        f"dataset {s['root']} (source {s['source']})",
        f"camera {cam['width']}x{cam['height']}, fx {cam['fx']:.3f}, fy {cam['fy']:.3f}, "
        f"cx {cam['cx']:.3f}, cy {cam['cy']:.3f}, distortion {dist}",
        f"keypoints {s['num_keypoints']}",
        *format_scale(s.get("keypoint_scale")),
    ]
    for split, e in s["splits"].items():
        lines.append(f"split {split}: {e['sequences']} sequences, {e['frames']} frames")
        if not e["frames"]:
            continue
        fps = e["frames_per_sequence"]
        lines.append(
            f"  frames per sequence: min {fps['min']}, mean {fps['mean']:.1f}, max {fps['max']}; "
            f"missing frame numbers: {e['missing_frame_numbers']}"
        )
        if e.get("seconds_per_frame") is not None:
            lines.append(f"  time between frames: {e['seconds_per_frame']:.6g} s (median)")
        img = e["images"]
        sizes = ", ".join(f"{k} x{v}" for k, v in img["sizes"].items()) or "none read"
        lines.append(
            f"  images: {img['stat']} stat'ed, {img['headers_read']} headers read ({sizes}), {img['decoded']} decoded"
        )
        lines.append(f"  labelled frames: {e['labelled_frames']}")
        if e["labelled_frames"]:
            qn, tz = e["quat_norm"], e["tz"]
            lines.append(f"  quaternion norm: {qn['min']:.6f} .. {qn['max']:.6f}")
            lines.append(f"  Tz: {tz['min']:.3f} .. {tz['max']:.3f} m")
            lines.append(f"  projected keypoints inside the image: {100 * e['keypoints_inside']:.1f} %")
        if "keypoints_2d" in e:
            kp = e["keypoints_2d"]
            lines.append(
                f"  stored 2D keypoints vs projection: mean {kp['mean_px']:.4f} px, max {kp['max_px']:.4f} px "
                f"over {kp['frames']} frames"
            )
    if report.problems:
        lines.append(f"problems ({len(report.problems)} listed):")
        lines += [f"  - {p}" for p in report.problems]
    else:
        lines.append("no problems found")
    return "\n".join(lines)


