"""``spacepose predict``: poses for unlabelled image sequences, in the SPARK submission schema.

``spacepose predict --checkpoint CKPT --images DIR --camera camera.json --points points.json --out
OUT [--boxes boxes.csv]`` reads ``DIR/<sequence>/<file>`` (or a flat folder: one sequence
named after it), orders frames by the number in the file name, and writes ``OUT/predictions.csv``
in the SPARK submission schema (``filename, sequence, Tx, Ty, Tz, Qx, Qy, Qz, Qw``; "nan" where PnP
failed) and ``OUT/keypoints.csv`` with the keypoints, confidences and PnP outcome of every frame.

Crops come from the boxes file where it has the frame, else from the pose track, exactly as
``spacepose track`` crops them (``spacepose.inference.pose_sequences``), so the two give the same
per-frame poses. Triplets use the config's gap with clamped edges and
every frame as a target, so a prediction exists for every frame (the submission needs them all).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from spacepose.data.folders import (
    FOLDER_SPLIT,
    first_image,
    image_folder_dataset,
    read_boxes_csv,
)
from spacepose.data.records import DataError
from spacepose.inference import (
    check_keypoint_count,
    default_crop_source,
    pose_sequences,
    window_description,
)
from spacepose.inference.options import model_for_inference
from spacepose.reports.files import write_keypoints_csv, write_predictions


@dataclass
class PredictOutcome:
    """What ``predict_images`` wrote and how it went."""

    predictions_csv: Path
    keypoints_csv: Path
    frames: int
    sequences: int
    without_pose: int
    window: str


def predict_images(checkpoint: Path | str, images: Path, camera_path: Path, points: Path, out: Path,
                   boxes: Path | None = None, device: str | None = None, test_rotations: int | None = None,
                   progress: bool = True, overrides: list[str] | None = None) -> PredictOutcome:
    """Pose every frame of an image folder (``DIR/<sequence>/<file>`` or flat) and write
    ``out/predictions.csv`` (SPARK submission schema) and ``out/keypoints.csv``. ``overrides``:
    ``eval.*`` / ``infer.*`` / ``track.*`` settings over the checkpoint's."""
    from spacepose.data.table import read_camera_json, read_image_size, read_points_json

    model, cfg, torch_device = model_for_inference(checkpoint, device, overrides, test_rotations)
    keypoints_3d, names = read_points_json(points, cfg.data.mockup_scale)  # as the model was trained
    images = Path(images)
    if not images.is_dir():
        raise DataError(f"--images {images}: image folder not found")
    first = first_image(images)
    camera = read_camera_json(camera_path, default_size=read_image_size(first) if first else None)
    dataset = image_folder_dataset(images, camera, keypoints_3d, names)
    check_keypoint_count(dataset, cfg, checkpoint)
    given_boxes = read_boxes_csv(boxes) if boxes is not None else None
    crops = default_crop_source(dataset, cfg, given_boxes)
    predictions = pose_sequences(model, cfg, dataset, FOLDER_SPLIT, torch_device, crops, progress).predictions
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_predictions(out / "predictions.csv", predictions)
    write_keypoints_csv(out / "keypoints.csv", predictions)
    poses = predictions.poses
    failed = int((~poses.success).sum()) if poses is not None else len(predictions)
    return PredictOutcome(out / "predictions.csv", out / "keypoints.csv", len(predictions),
                          len(dataset.split(FOLDER_SPLIT)), failed, window_description(cfg, dataset.fps))
