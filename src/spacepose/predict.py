"""``spacepose predict``: poses for unlabelled image sequences, in the SPARK submission schema.

``spacepose predict --checkpoint CKPT --images DIR --camera camera.json --points points.json --out
preds.csv [--boxes boxes.csv]`` reads ``DIR/<sequence>/<file>`` (or a flat folder: one sequence
named after it), orders frames by the number in the file name, and writes the SPARK submission
schema (``filename, sequence, Tx, Ty, Tz, Qx, Qy, Qz, Qw``; "nan" where PnP failed) plus, beside
it, ``<out stem>_keypoints.csv`` with the keypoints, confidences and PnP outcome of every frame.

Crops come from the boxes file where it has the frame, else they are tracked
(``spacepose.inference.predict_tracked``). Triplets use the config's gap with clamped edges and
every frame as a target, so a prediction exists for every frame (the submission needs them all).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from spacepose.data.folders import FOLDER_SPLIT, first_image, image_folder_dataset, read_boxes_csv
from spacepose.data.records import DataError
from spacepose.inference import (
    check_keypoint_count,
    predict_tracked,
    resolve_device,
    window_description,
    with_test_rotations,
)
from spacepose.report import write_keypoints_csv, write_predictions
from spacepose.resources import capped_threads


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--checkpoint", type=Path, required=True, help="checkpoint file or run folder")
    parser.add_argument("--images", type=Path, required=True, help="DIR/<sequence>/<file> or a flat folder of frames")
    parser.add_argument("--camera", type=Path, required=True, help="camera.json (cameraMatrix, distCoeffs, Nu, Nv)")
    parser.add_argument("--points", type=Path, required=True, help="points.json: the 3D keypoints of the model")
    parser.add_argument("--out", type=Path, required=True, help="predictions CSV (SPARK submission schema)")
    parser.add_argument("--boxes", type=Path, default=None,
                        help="CSV of filename,bbox_xmin,bbox_ymin,bbox_xmax,bbox_ymax (else boxes are tracked)")
    parser.add_argument("--device", default=None, help="cpu or cuda (default: cuda when available)")
    parser.add_argument("--test-rotations", type=int, choices=(1, 2, 4), default=None,
                        help="average the heatmaps over this many quarter turns of each crop "
                             "(default: the config's eval.test_rotations)")


def run(args: argparse.Namespace) -> int:
    from spacepose.checkpoint import CheckpointError, load_model
    from spacepose.data.table import read_camera_json, read_image_size, read_points_json

    device = resolve_device(args.device)
    try:
        model, cfg = load_model(args.checkpoint, device)
    except CheckpointError as exc:  # one clear line from the CLI, no traceback
        raise DataError(str(exc)) from None
    cfg = with_test_rotations(cfg, args.test_rotations)
    keypoints_3d, names = read_points_json(args.points, cfg.data.mockup_scale)  # as the model was trained
    images = Path(args.images)
    if not images.is_dir():
        raise DataError(f"{images}: image folder not found")
    first = first_image(images)
    camera = read_camera_json(args.camera, default_size=read_image_size(first) if first else None)
    dataset = image_folder_dataset(images, camera, keypoints_3d, names)
    check_keypoint_count(dataset, cfg, args.checkpoint)
    boxes = read_boxes_csv(args.boxes) if args.boxes is not None else None
    if cfg.train.threads > 0 and device.type == "cpu":
        torch.set_num_threads(capped_threads(cfg.train.threads))
    print(f"spacepose predict: {window_description(cfg, dataset.fps)}")
    predictions = predict_tracked(model, cfg, dataset, FOLDER_SPLIT, device, boxes=boxes)
    write_predictions(args.out, predictions)
    keypoints_path = args.out.with_name(f"{args.out.stem}_keypoints.csv")
    write_keypoints_csv(keypoints_path, predictions)
    poses = predictions.poses
    failed = int((~poses.success).sum()) if poses is not None else len(predictions)
    print(
        f"spacepose predict: {len(predictions)} frames in {len(dataset.split(FOLDER_SPLIT))} sequences; "
        f"{failed} without a pose; wrote {args.out} and {keypoints_path}"
    )
    return 0
