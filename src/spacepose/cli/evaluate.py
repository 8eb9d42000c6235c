"""``spacepose evaluate``: a checkpoint on a labelled split -> metrics.json, report.md, tables and overlays."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from spacepose.cli import common

CROP_MODES = ("annotated", "tracked")  # spacepose.inference.split.CROP_MODES (checked by a test)
DISTANCE_EDGES = (5.0, 8.0)  # spacepose.metrics.DISTANCE_EDGES (checked by a test)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    common.add_checkpoint(parser)
    common.add_dataset(parser)
    parser.add_argument("--split", default="test", help="the split to evaluate (default test)")
    common.add_out_folder(parser, "metrics.json, report.md, CSVs, plots and overlays")
    common.add_device(parser)
    parser.add_argument("--batch-size", type=int, default=None, help="default: the config's eval.batch_size")
    parser.add_argument("--limit-frames", type=int, default=None, help="evaluate about N evenly spaced frames")
    parser.add_argument("--overlays", type=int, default=12, help="number of qualitative overlays (0: none)")
    parser.add_argument("--crop", choices=CROP_MODES, default="annotated",
                        help="crops from annotated boxes (the paper) or from the frames before (tracked)")
    parser.add_argument("--distance-bins", type=float, nargs="+", default=list(DISTANCE_EDGES), metavar="M",
                        help="range bin edges in metres (default 5 8: close < 5 <= mid < 8 <= far)")
    common.add_workers(parser, what="DataLoader workers")
    common.add_test_rotations(parser)
    common.add_no_progress(parser)
    common.add_inference_overrides(parser)


def summary_lines(result: dict[str, Any], out_dir: Path) -> list[str]:
    """What the command prints: the headline metrics of metrics.json and where the report is."""
    m = result["metrics"]
    lines = [f"spacepose evaluate: {result['evaluation']['frames']} frames of {result['dataset']['root']} / "
             f"{result['dataset']['split']}", f"  window: {result['evaluation']['window']}"]
    lines += [f"note: {note}" for note in result["notes"]]
    if m:
        lines.append(f"  PCK@10/5/1 {m['pck10_pred']:.2f} / {m['pck5_pred']:.2f} / {m['pck1_pred']:.2f} % (predicted box), "
                     f"{m['pck10_gt']:.2f} / {m['pck5_gt']:.2f} / {m['pck1_gt']:.2f} % (ground-truth box)")
        lines.append(f"  E_t {m['e_t']:.4f} m  E_q {m['e_q_deg']:.3f} deg  E_P {m['e_pose']:.4f}  "
                     f"SPEED+ {m['speed_score_thresholded']:.4f} (thresholded)")
    lines.append(f"  PnP failures: {result['failures']['count']} ({100 * (result['failures']['rate'] or 0):.2f} %)")
    lines.append(f"  report: {out_dir / 'report.md'}")
    return lines


def run(args: argparse.Namespace) -> int:
    from spacepose import metrics
    from spacepose.config import ConfigError
    from spacepose.pipeline.evaluate import evaluate_checkpoint

    try:
        edges = tuple(args.distance_bins)
        metrics.distance_bins(edges)
    except ValueError as exc:
        raise ConfigError(f"--distance-bins: {exc}") from None
    for name in ("batch_size", "limit_frames"):
        value = getattr(args, name)
        if value is not None and value < 1:
            raise ConfigError(f"--{name.replace('_', '-')} must be >= 1, got {value}")
    result = evaluate_checkpoint(
        args.checkpoint, args.data, args.out, split=args.split, format=args.format, camera=args.camera,
        points=args.points, device=args.device, batch_size=args.batch_size, limit_frames=args.limit_frames,
        overlays=args.overlays, crop=args.crop, distance_edges=edges, workers=args.workers,
        test_rotations=args.test_rotations, splits=args.splits, progress=not args.no_progress,
        overrides=args.overrides,
    )
    print("\n".join(summary_lines(result, Path(args.out))))
    return 0
