"""``spacepose track``: sequence-level pose, per-frame PnP filtered on SE(3) with look-alike hypotheses.

    spacepose track --checkpoint CK --data DIR --split test --out OUT [--smooth]     # labelled
    spacepose track --checkpoint CK --images DIR --camera camera.json --points points.json --out OUT
    spacepose track --checkpoint CK --video FILE --camera camera.json --points points.json --out OUT
"""

from __future__ import annotations

import argparse
from pathlib import Path

from spacepose.cli import common


def add_arguments(parser: argparse.ArgumentParser) -> None:
    common.add_checkpoint(parser)
    common.add_footage(parser, "a dataset folder (neutral, SPADES-RGB or SPARK-2024 layout)",
                       "the split of --data to track (default test)")
    common.add_out_folder(parser, "poses.csv, frame_poses.csv, keypoints.csv, report.md, metrics.json, overlay video")
    parser.add_argument("--smooth", action="store_true", help="add the offline forward-backward (RTS) pass")
    parser.add_argument("--boxes", type=Path, default=None,
                        help="CSV of sequence,filename,bbox_xmin,bbox_ymin,bbox_xmax,bbox_ymax for frames whose box you know")
    common.add_device(parser)
    common.add_test_rotations(parser)
    common.add_no_progress(parser)
    common.add_inference_overrides(parser)


def run(args: argparse.Namespace) -> int:
    from spacepose.pipeline.track import track_dataset

    dataset, split = common.load_footage(args)
    result = track_dataset(args.checkpoint, dataset, split, args.out, smooth=args.smooth, device=args.device,
                           test_rotations=args.test_rotations, overrides=args.overrides, boxes=args.boxes,
                           progress=not args.no_progress)
    for name, row in result["comparison"].items():
        print(f"  {name:20s} E_t {row['e_t']:.4f} m  E_q {row['e_q_deg']:.2f} / {row['e_q_deg_median']:.2f} deg "
              f"(mean / median)  > 90 deg {row['far_pct']:.2f} %  jitter {row['jitter_deg']:.3f} deg")
    print(f"spacepose track: {result['frames']} frames; filter {result['filter_ms_per_frame']:.3f} ms/frame; "
          f"report {args.out / 'report.md'}")
    sure = result["config"]["track"]["sure_confidence"]
    if result["frames"] and result["sure_frames_pct"] < 50.0:
        print(f"note: only {result['sure_frames_pct']:.0f} % of frames reach track.sure_confidence {sure}; an "
              f"unsure frame never re-initialises a track (it waits track.max_coast frames): for a model this "
              f"unsure, consider track.confidence_scale=validation (the threshold on the model's own confidence "
              f"scale) or track.sure_confidence below {sure}")
    return 0
