"""``spacepose predict``: poses for unlabelled image sequences (OUT/predictions.csv, OUT/keypoints.csv)."""

from __future__ import annotations

import argparse
from pathlib import Path

from spacepose.cli import common


def add_arguments(parser: argparse.ArgumentParser) -> None:
    common.add_checkpoint(parser)
    parser.add_argument("--images", type=Path, required=True, help="DIR/<sequence>/<file> or a flat folder of frames")
    parser.add_argument("--camera", type=Path, required=True, help="camera.json (cameraMatrix, distCoeffs, Nu, Nv)")
    parser.add_argument("--points", type=Path, required=True, help="points.json: the 3D keypoints of the model")
    common.add_out_folder(parser, "predictions.csv (SPARK submission schema) and keypoints.csv")
    parser.add_argument("--boxes", type=Path, default=None,
                        help="CSV of sequence,filename,bbox_xmin,bbox_ymin,bbox_xmax,bbox_ymax "
                             "(frames it lacks are cropped from the frames before)")
    common.add_device(parser)
    common.add_test_rotations(parser)
    common.add_no_progress(parser)
    common.add_inference_overrides(parser)


def run(args: argparse.Namespace) -> int:
    from spacepose.pipeline.predict import predict_images

    outcome = predict_images(args.checkpoint, args.images, args.camera, args.points, args.out, boxes=args.boxes,
                             device=args.device, test_rotations=args.test_rotations,
                             progress=not args.no_progress, overrides=args.overrides)
    print(f"spacepose predict: {outcome.window}")
    print(f"spacepose predict: {outcome.frames} frames in {outcome.sequences} sequences; {outcome.without_pose} "
          f"without a pose; wrote {outcome.predictions_csv} and {outcome.keypoints_csv}")
    return 0
