"""What a model's confidence says about its poses, on absolute thresholds and on the model's own scale.

    python benchmarks/confidence_scale.py --data runs/shift/seed0/looks/polygons --split test \
        --val-data runs/shift/seed0/mixed/data --model cpu-single-frame=zoo:cpu-single-frame \
        --model sigma1-n-ma=runs/shift/seed0/arms/X/n-ma/best.pt --out runs/confidence/polygons.json

For each model (``NAME=CHECKPOINT``, a run's best.pt or ``zoo:NAME``):

- its scale: the median frame confidence (keypoints' mean heatmap peak) on its validation split, one
  view, annotated crops: the checkpoint's own ``metrics.confidence_median`` where it records one
  (training's validation), else measured so on ``--val-data``'s val split (a zoo entry);
- on ``--data``'s ``--split`` (annotated crops, the model's test-time turns, PnP as evaluate): for the
  tracker's sure threshold, absolute (``track.sure_confidence`` 0.8) and on the model's scale
  (``models.loading.scaled_sure_confidence``: 0.8 x its median / ``config.CPU_CONFIDENCE_MEDIAN``,
  what ``track.confidence_scale=validation`` gives),
  the share of frames that are sure, the share of sure frames posed more than ``--far-deg`` (20) deg
  off, and the share of such far-off frames that are sure (a wrong pose a track would believe).

Work is fixed by the data; the numbers do not depend on the machine beyond float round-off.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

from spacepose.config import TrackConfig
from spacepose.data import load_dataset
from spacepose.inference.options import model_for_inference
from spacepose.inference.split import predict_split
from spacepose.metrics import rotation_error
from spacepose.models.loading import scaled_sure_confidence
from spacepose.tracking.tracker import frame_confidence
from spacepose.weights.checkpoint import load_checkpoint


def scale_of(checkpoint: str, val_data: Path, device: torch.device, overrides: list[str]) -> float:
    """The median frame confidence on the val split, one view (training validation's figure)."""
    model, cfg, _ = model_for_inference(checkpoint, str(device), ["eval.test_rotations=1", *overrides])
    predictions, _ = predict_split(model, cfg, load_dataset(val_data), "val", device, "annotated", progress=False)
    return float(np.median(frame_confidence(predictions.confidence)))


def threshold_rows(confidence: np.ndarray, far: np.ndarray, thresholds: dict[str, float]) -> dict[str, dict]:
    """Per named threshold: sure share, far-off share among sure frames, sure share among far-off frames (%)."""
    rows = {}
    for name, value in thresholds.items():
        sure = confidence >= value
        rows[name] = {"threshold": value, "sure_pct": 100.0 * sure.mean(),
                      "far_among_sure_pct": 100.0 * far[sure].mean() if sure.any() else float("nan"),
                      "sure_among_far_pct": 100.0 * sure[far].mean() if far.any() else float("nan")}
    return rows


def measure(name: str, checkpoint: str, args: argparse.Namespace, device: torch.device) -> dict:
    threads = [f"infer.threads={args.threads}"]
    recorded = (load_checkpoint(checkpoint).get("metrics") or {}).get("confidence_median")
    if recorded is None and args.val_data is None:
        raise SystemExit(f"--model {name}={checkpoint}: it records no validation confidence; give --val-data")
    median = float(recorded) if recorded is not None else scale_of(checkpoint, args.val_data, device, threads)
    model, cfg, _ = model_for_inference(checkpoint, str(device), threads)
    predictions, _ = predict_split(model, cfg, load_dataset(args.data), args.split, device, "annotated", progress=False)
    e_q = np.degrees(rotation_error(predictions.poses.q, predictions.q_gt))
    far = np.where(np.isfinite(e_q), e_q > args.far_deg, True)  # a failed pose counts as far off
    confidence = frame_confidence(predictions.confidence)
    sure = TrackConfig().sure_confidence
    thresholds = {f"absolute {sure:g}": sure, "model's scale": scaled_sure_confidence(sure, median)}
    return {"model": name, "checkpoint": checkpoint, "val_median": median, "recorded": recorded is not None,
            "test_median": float(np.median(confidence)), "frames": len(confidence), "far_pct": 100.0 * far.mean(),
            "thresholds": threshold_rows(confidence, far, thresholds)}


def markdown(rows: list[dict], far_deg: float) -> str:
    lines = [f"| model | val median | test median | frames > {far_deg:g} deg | threshold | sure frames | "
             f"> {far_deg:g} deg among sure | sure among > {far_deg:g} deg |", "|---|---|---|---|---|---|---|---|"]
    for row in rows:
        recorded = "" if row["recorded"] else " (measured)"
        for label, t in row["thresholds"].items():
            lines.append(f"| {row['model']} | {row['val_median']:.3f}{recorded} | {row['test_median']:.3f} | "
                         f"{row['far_pct']:.1f} % | {label} {t['threshold']:.3f} | {t['sure_pct']:.1f} % | "
                         f"{t['far_among_sure_pct']:.2f} % | {t['sure_among_far_pct']:.1f} % |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", type=Path, required=True, help="a labelled dataset to test on")
    parser.add_argument("--split", default="test")
    parser.add_argument("--val-data", type=Path, help="the dataset whose val split gives the scale of a checkpoint "
                        "that records none (a zoo entry)")
    parser.add_argument("--model", action="append", required=True, metavar="NAME=CHECKPOINT")
    parser.add_argument("--far-deg", type=float, default=20.0)
    parser.add_argument("--out", type=Path, help="write the rows as JSON here")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    models = []
    for text in args.model:
        if "=" not in text:
            parser.error(f"--model {text!r}: expected NAME=CHECKPOINT")
        models.append(text.split("=", 1))
    device = torch.device("cpu")
    rows = [measure(name, checkpoint, args, device) for name, checkpoint in models]
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(rows, indent=1) + "\n")
    print(markdown(rows, args.far_deg))
    return 0


if __name__ == "__main__":
    sys.exit(main())
