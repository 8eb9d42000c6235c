"""Flags that several commands share, defined once so that a flag means the same everywhere.

Importing this module loads no torch: ``spacepose --help`` and every command's ``--help`` stay fast.
"""

from __future__ import annotations

import argparse
from pathlib import Path

DATA_FORMATS = ("auto", "neutral", "spades", "spark")
TEST_ROTATIONS = (1, 2, 4)


def add_checkpoint(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--checkpoint", required=True,
                        help="a checkpoint file, a run folder (best.pt, else last.pt), zoo:NAME or a .onnx file")


def add_out_folder(parser: argparse.ArgumentParser, what: str, required: bool = True,
                   default: Path | None = None) -> None:
    """``--out`` is always a folder; ``what`` says what the command writes into it."""
    parser.add_argument("--out", type=Path, required=required, default=default, metavar="DIR",
                        help=f"output folder: {what}")


def add_dataset(parser: argparse.ArgumentParser, required: bool = True) -> None:
    """``--data`` (a dataset folder), ``--format``, ``--camera``, ``--points``, ``--splits``."""
    parser.add_argument("--data", type=Path, required=required,
                        help="a dataset folder (neutral, SPADES-RGB or SPARK-2024 layout)")
    add_data_options(parser)


def add_data_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--format", choices=DATA_FORMATS, default="auto", help="dataset layout (default: detect)")
    parser.add_argument("--camera", type=Path, default=None, help="camera.json overriding (or supplying) the dataset's")
    parser.add_argument("--points", type=Path, default=None,
                        help="points.json: the 3D keypoints, overriding (or, for SPARK, supplying) the dataset's")
    parser.add_argument("--splits", type=Path, default=None, metavar="DIR",
                        help="folder of <split>.txt sequence lists regrouping the dataset's sequences")


def add_footage(parser: argparse.ArgumentParser, data_help: str, split_help: str) -> None:
    """The frames a command works through in time order: ``--data`` (a split of a dataset),
    ``--images`` or ``--video`` (with ``--camera``, ``--points``, ``--fps``); read by ``load_footage``."""
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--data", type=Path, help=data_help)
    source.add_argument("--images", type=Path, help="an image sequence: DIR/<sequence>/<file> or a flat folder, in time order")
    source.add_argument("--video", type=Path, help="a video file (read with OpenCV's VideoCapture)")
    add_data_options(parser)
    parser.add_argument("--split", default="test", help=split_help)
    parser.add_argument("--fps", type=float, default=None, help="frame rate of --images (default 10) or --video (default: its own)")


def load_footage(args: argparse.Namespace):
    """(dataset, split) of ``add_footage``'s flags; a video's frames are extracted into OUT/frames."""
    from spacepose.data import load_dataset
    from spacepose.pipeline.track import footage_dataset

    if args.data is not None:
        dataset = load_dataset(args.data, format=args.format, camera=args.camera, points=args.points,
                               splits=args.splits, images_of=[args.split])
        return dataset, args.split
    return footage_dataset(args.images, args.video, args.camera, args.points, args.fps, args.out / "frames")


def add_device(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--device", default=None,
                        help="cpu, cuda or cuda:N (default: the config's infer.device, auto: cuda when available)")


def add_test_rotations(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--test-rotations", type=int, choices=TEST_ROTATIONS, default=None,
                        help="average the heatmaps over this many quarter turns of each crop "
                             "(default: the config's eval.test_rotations)")


def add_inference_overrides(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("overrides", nargs="*", metavar="KEY=VALUE",
                        help="settings over the checkpoint's: eval.*, infer.* and track.* keys "
                             "(e.g. eval.pnp_checks=opencv track.sure_confidence=0.6)")


def add_workers(parser: argparse.ArgumentParser, default: int | None = None, what: str = "worker processes") -> None:
    parser.add_argument("--workers", type=int, default=default,
                        help=f"{what} (default: {'the config' + chr(39) + 's data.workers' if default is None else default}"
                             f"{'; 0: one per usable core' if default == 0 else ''})")


def add_no_progress(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
