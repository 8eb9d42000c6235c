"""What the test-time views' guide does to a track: the pseudo-labels `spacepose adapt` would learn.

    python benchmarks/views_guide.py --checkpoint runs/shift/seed0/arms/ARM/ma/best.pt \
        --data runs/shift/seed0/footage-train/looks/camera --split train --sequences 80 \
        --angle 180 --angle 20 --angle 10 --angle 5 track.confidence_scale=validation

Tracks the first ``--sequences`` sequences of a labelled split as `spacepose adapt` tracks its
footage (``inference.track.track_split``, crops from the track, smoothed), once per ``--angle`` of
``track.view_spread_unsure_deg`` (180: off; below it a frame whose test-time views disagree by more
leaves its attitude to the track's motion), the views' spread measured every time. Printed per angle,
against the split's labels (never used by the tracking): the frames the smoothed track keeps (a sure
frame supports them: what becomes a pseudo-label), their mean / median E_q, how many are wrong
(E_q > 30 deg); of the frames whose views disagree (spread above ``--flag``), how many are kept
right and kept wrong; and the per-frame PnP poses' wrong frames, with how many of them the views flag.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np
import torch

from spacepose import metrics
from spacepose.config import with_overrides
from spacepose.data import load_dataset
from spacepose.inference import check_keypoint_count
from spacepose.inference.options import model_for_inference
from spacepose.inference.track import TrackRun, track_split
from spacepose.pipeline.adapt import tracked_poses

WRONG_DEG = 30.0


def errors_deg(q: np.ndarray, q_true: np.ndarray) -> np.ndarray:
    """(F,) E_q in degrees, NaN where ``q`` is."""
    out = np.full(len(q), np.nan)
    posed = np.all(np.isfinite(q), axis=1)
    out[posed] = np.degrees(metrics.rotation_error(q[posed], q_true[posed]))
    return out


def row(angle: float, run: TrackRun, flag_deg: float, seconds: float) -> str:
    """One table row of ``run`` (tracked at ``angle``)."""
    p = run.predictions
    q, _, kept = tracked_poses(run)
    tracked = errors_deg(q, p.q_gt)
    flagged = p.view_spread_deg > flag_deg
    per_frame = errors_deg(np.where(p.poses.success[:, None], p.poses.q, np.nan), p.q_gt)
    wrong_frames = np.nan_to_num(per_frame, nan=180.0) > WRONG_DEG
    kept_errors = tracked[kept]
    return (f"| {angle:g} | {kept.sum()} of {len(kept)} | {kept_errors.mean():.2f} / {np.median(kept_errors):.2f} | "
            f"{(kept_errors > WRONG_DEG).sum()} | {flagged.sum()}: {(flagged & kept & (tracked <= WRONG_DEG)).sum()} / "
            f"{(flagged & kept & (tracked > WRONG_DEG)).sum()} | {wrong_frames.sum()} ({(wrong_frames & flagged).sum()}) "
            f"| {seconds / 60:.1f} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--checkpoint", type=Path, required=True)
    parser.add_argument("--data", type=Path, required=True, help="a labelled neutral dataset (the labels only score)")
    parser.add_argument("--split", default="test")
    parser.add_argument("--sequences", type=int, default=None, help="only the split's first N sequences")
    parser.add_argument("--angle", type=float, action="append", default=None,
                        help="a value of track.view_spread_unsure_deg to track with (deg; 180: off), repeated; "
                             "default 180 and 10")
    parser.add_argument("--flag", type=float, default=10.0, help="the spread (deg) above which a frame counts as flagged")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="tracking overrides (eval.*, infer.*, track.*)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    model, cfg, _ = model_for_inference(args.checkpoint, "cpu", [*args.overrides, "eval.view_spread=true"])
    data = load_dataset(args.data)
    check_keypoint_count(data, cfg, args.checkpoint)
    sequences = list(data.split(args.split))[: args.sequences]
    footage = dataclasses.replace(data, splits={"test": sequences}).with_mockup_scale(cfg.data.mockup_scale)
    print(f"{sum(len(s.frames) for s in sequences)} frames of {args.data} / {args.split}, {len(sequences)} sequences")
    print(f"| view_spread_unsure_deg | frames kept | kept E_q mean / median (deg) | kept wrong (> {WRONG_DEG:g}) | "
          f"views spread > {args.flag:g}: kept right / kept wrong | per-frame wrong (flagged) | minutes |")
    print("|---|---|---|---|---|---|---|")
    for angle in args.angle or [180.0, 10.0]:
        guided = with_overrides(cfg, [f"track.view_spread_unsure_deg={angle:g}"])
        start = time.perf_counter()
        run = track_split(model, guided, footage, "test", torch.device("cpu"), smooth=True, progress=False)
        print(row(angle, run, args.flag, time.perf_counter() - start), flush=True)


if __name__ == "__main__":
    main()
