"""``spacepose validate-data``: check a dataset folder and report its contents (exit 1 with problems)."""

from __future__ import annotations

import argparse
from pathlib import Path

from spacepose.cli import common


def _count(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a count >= 0, got {text}")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("path", type=Path, help="dataset folder")
    parser.add_argument(
        "--format", default="auto", choices=common.DATA_FORMATS, help="dataset layout (default: detect)"
    )
    parser.add_argument("--camera", type=Path, default=None, help="camera.json overriding the dataset's")
    parser.add_argument(
        "--points", type=Path, default=None, help="points.json (3D keypoints) overriding or supplying the dataset's"
    )
    parser.add_argument("--splits", type=Path, default=None, help="folder of <split>.txt sequence lists")
    parser.add_argument(
        "--mockup-scale", choices=("multiply", "divide"), default="multiply",
        help="how points.json's mockup_scale_ratio r gives metres: keypoints * r (multiply, the default) or / r "
             "(divide); the report says which one fits the data",
    )
    parser.add_argument("--decode-sample", type=_count, default=50, help="images per split to decode (default 50)")
    parser.add_argument(
        "--header-sample", type=_count, default=1000, help="images per split whose header is read (default 1000)"
    )
    parser.add_argument("--decode-all", action="store_true", help="decode every image (slow on large datasets)")


def run(args: argparse.Namespace) -> int:
    """Load and check the dataset; print the report; 0 when clean, 1 with problems (DataError included)."""
    from spacepose.data import load_dataset
    from spacepose.data.records import DataError
    from spacepose.data.validate import format_report, validate_dataset

    try:
        dataset = load_dataset(
            args.path, format=args.format, camera=args.camera, points=args.points, splits=args.splits,
            mockup_scale=args.mockup_scale,
        )
    except DataError as exc:
        print(f"problem: {exc}")
        return 1
    report = validate_dataset(
        dataset, decode_sample=args.decode_sample, header_sample=args.header_sample, decode_all=args.decode_all
    )
    print(format_report(report))
    return 0 if report.ok else 1

