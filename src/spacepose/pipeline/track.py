"""``spacepose track``: sequence-level pose, per-frame PnP filtered on SE(3) with look-alike hypotheses.

    spacepose track --checkpoint CK --data DIR --split test --out OUT [--smooth]     # labelled
    spacepose track --checkpoint CK --images DIR --camera camera.json --points points.json --out OUT
    spacepose track --checkpoint CK --video FILE --camera camera.json --points points.json --out OUT

Frames are processed in time order (``spacepose.inference.track``): each frame is cropped where the
track predicts the spacecraft (a whole-image pass when there is no track), posed by PnP, and the
pose, with its look-alikes, goes to the sequence's filter (``spacepose.tracking``). Online by
default: frame t's tracked pose uses no frame after t + the model's look-ahead (printed), over
which it is smoothed (a fixed lag: the network waits for those frames anyway); ``--smooth`` adds
an offline forward-backward (RTS) pass over whole sequences.

Writes to OUT: ``poses.csv`` (the SPARK submission schema plus the filtered angular velocity
wx, wy, wz in deg/s, camera axes, and velocity vx, vy, vz in m/s; the smoothed track with
``--smooth``, the online one in ``poses_online.csv``), ``frame_poses.csv`` (the per-frame PnP poses,
SPARK schema), ``keypoints.csv``; with labels ``metrics.json`` and ``report.md`` (per-frame against
tracked: E_t, E_q mean and median, E_P, frames > 90 deg off, jitter); ``overlay_<sequence>.mp4``
(truth green, estimate pink, body axes) and ``trajectory_<sequence>.png`` for the first sequence.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from spacepose.data.folders import read_boxes_csv
from spacepose.data.records import DataError, Dataset
from spacepose.inference import check_keypoint_count, window_description
from spacepose.inference.options import model_for_inference
from spacepose.inference.track import track_split
from spacepose.reports.tracking import write_outputs


def check_time_order(dataset: Dataset, split: str) -> None:
    """DataError naming the sequence when its frames' timestamps do not increase with their numbers."""
    for sequence in dataset.split(split):
        times = [float(f.timestamp) for f in sequence.frames]
        for a, b, frame in zip(times, times[1:], sequence.frames[1:]):
            if not b > a:
                raise DataError(f"sequence {sequence.name}: frame {frame.filename} is at {b} s, not after the "
                                f"previous frame's {a} s; tracking needs frames in time order")


def footage_dataset(images: Path | None, video: Path | None, camera_path: Path | None, points: Path | None,
                    fps: float | None, frames_dir: Path) -> tuple[Dataset, str]:
    """An unlabelled dataset of an image folder (``images``) or a video (``video``, its frames
    extracted into ``frames_dir``), with the user's camera and 3D keypoints; and its one split's name.
    ``fps``: the frame rate (default: the video's own, else ``FOLDER_FPS``)."""
    from spacepose.data.folders import (
        FOLDER_FPS,
        FOLDER_SPLIT,
        extract_video_frames,
        first_image,
        image_folder_dataset,
        video_fps,
    )
    from spacepose.data.table import (
        read_camera_json,
        read_dataset_points,
        read_image_size,
    )

    if camera_path is None or points is None:
        raise DataError("--images and --video need --camera camera.json and --points points.json")
    rate = fps or FOLDER_FPS
    if video is not None:
        rate = fps or video_fps(video) or FOLDER_FPS
        images = extract_video_frames(video, frames_dir)
    if images is None or not Path(images).is_dir():
        raise DataError(f"--images {images}: folder not found")
    keypoints_3d, names, ratio = read_dataset_points(points, "multiply")  # track_dataset turns it to the model's
    first = first_image(Path(images))
    camera = read_camera_json(camera_path, default_size=read_image_size(first) if first else None)
    dataset = image_folder_dataset(images, camera, keypoints_3d, names, fps=rate)
    return dataclasses.replace(dataset, mockup_scale_ratio=ratio, mockup_scale="multiply"), FOLDER_SPLIT


def track_dataset(checkpoint: Path | str, dataset: Dataset, split: str, out: Path, smooth: bool = False,
                  device: str | None = None, test_rotations: int | None = None, setup: str | None = None,
                  progress: bool = True, overrides: list[str] | None = None, boxes: Path | None = None) -> dict:
    """Track a split of a loaded dataset with a checkpoint and write every output to ``out``
    (checked first: keypoint count, split, time order); ``overrides``: ``track.key=value`` settings
    over the checkpoint's (``eval.*``, ``infer.*``, ``track.*``); ``boxes``: a boxes CSV for frames
    whose box is known. Returns the metrics.json content."""
    model, cfg, torch_device = model_for_inference(checkpoint, device, overrides, test_rotations)
    if split not in dataset.splits:
        raise DataError(f"--split {split}: {dataset.root} has splits {', '.join(dataset.splits)}")
    check_keypoint_count(dataset, cfg, checkpoint)
    dataset = dataset.with_mockup_scale(cfg.data.mockup_scale)  # points.json read as the model was trained
    check_time_order(dataset, split)
    if progress:
        print(f"spacepose track: {window_description(cfg, dataset.fps)}; "
              f"{'online + offline smoothing' if smooth else 'online'}", flush=True)
    given = read_boxes_csv(boxes) if boxes is not None else None
    run_result = track_split(model, cfg, dataset, split, torch_device, smooth=smooth, boxes=given, progress=progress)
    return write_outputs(out, run_result, cfg, dataset, split, {"checkpoint": str(checkpoint), "setup": setup})


