"""Tracking against per-frame poses on long sequences (the targets: benchmarks/results/tracking.md).

    python benchmarks/tracking.py --out runs/tracking --checkpoint zoo:cpu-single-frame \
        --checkpoint runs/windows/seed0/paper/best.pt

Data (generated once into OUT): 10 held-out sequences x 150 frames with the demo's generator
settings (256x192, tumbling at 6-20 deg/s, mixed backgrounds and lighting, seed 5), and a
cross-dataset set the models never saw the like of (320x240, a 40 deg field of view, Earth
backgrounds, hard lighting, tumbling at 10-30 deg/s, seed 6).

Per checkpoint and data set, the same model:
- per-frame, annotated crops (the paper's protocol), then the tracker replayed over those per-frame
  poses, online and smoothed;
- crops from the track (no labels: `spacepose track`'s path), per-frame and tracked;
and, for the crop target, PCK@10 and median E_q of per-frame poses on annotated against tracked
crops, and how the online track's ``supported`` flag separates the frames to trust. The filter's cost per frame is timed on a replay (the trackers alone, one thread).

What filtering can remove: the per-frame attitude errors' autocorrelation over 1, 5 and 10 frames
(body-frame rotation vectors, each sequence's mean taken out, frames within 30 deg of the truth),
and the mean E_q left by an oracle that averages each frame's true error over a centred window of
15 or 31 frames. A filter of per-frame poses averages over time, so where the errors stay
correlated over many frames (a view's keypoint bias), no filter reaches far below that oracle.
Prints the markdown recorded in benchmarks/results/tracking.md.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from spacepose import metrics
from spacepose.data import load_dataset
from spacepose.geometry import (
    quat_inverse,
    quat_multiply,
    quat_normalize,
    quat_to_rotvec,
)
from spacepose.inference import predict_split
from spacepose.inference.track import online_lag, track_lookalikes, track_split
from spacepose.models.loading import load_model
from spacepose.pose import PoseEstimate
from spacepose.synthetic.writer import GeneratorOptions, generate_dataset
from spacepose.tracking.tracker import SequenceTracker

SETS = {
    "demo-long": dict(sequences=10, frames=150, width=256, height=192, seed=5, background="mixed", lighting="mixed",
                      rotation_rate_deg_s=(6.0, 20.0)),
    "cross-long": dict(sequences=10, frames=150, width=320, height=240, seed=6, background="earth", lighting="hard",
                       rotation_rate_deg_s=(10.0, 30.0), horizontal_fov_deg=40.0),
}
KEYS = ("e_t", "e_q_deg", "e_q_deg_median", "e_pose", "far_pct", "jitter_deg")


def dataset_for(out: Path, name: str):
    root = out / name
    if not (root / "dataset.json").exists():
        options = GeneratorOptions(splits=(0.0, 0.0, 100.0), overwrite=True, **SETS[name])
        generate_dataset(root, options, progress=False)
    return load_dataset(root)


def replay(predictions, dataset, cfg) -> tuple[dict, dict, float]:
    """The tracker over stored per-frame results: online (over the model's look-ahead, as
    ``spacepose track``) and smoothed (q, t), and ms per frame of the trackers."""
    lookalikes = track_lookalikes(cfg, dataset.keypoints_3d)
    online = {"q": np.full((len(predictions), 4), np.nan), "t": np.full((len(predictions), 3), np.nan)}
    smooth = {"q": online["q"].copy(), "t": online["t"].copy()}
    poses, seconds = predictions.poses, 0.0
    for s in np.unique(predictions.sequence_index):
        rows = np.flatnonzero(predictions.sequence_index == s)
        frames = dataset.split("test")[s].frames
        tracker = SequenceTracker(lookalikes, dataset.keypoints_3d, dataset.camera, cfg.track)
        t0 = time.perf_counter()
        for r in rows:
            estimate = PoseEstimate(poses.q[r], poses.t[r], bool(poses.success[r]), poses.inliers[r], poses.reasons[r],
                                    float(poses.reprojection_px[r]))
            out = tracker.step(float(frames[predictions.frame_index[r]].timestamp), estimate,
                               predictions.keypoints[r], predictions.confidence[r])
            online["q"][r], online["t"][r] = out.q, out.t
        lag = online_lag(cfg)
        if lag > 0:  # as spacepose track: smoothed over the model's look-ahead
            for r, state in zip(rows, tracker.lagged(len(rows), lag)):
                if state is not None:
                    online["q"][r], online["t"][r] = state.q, state.t
        states = tracker.smoothed(len(rows))
        seconds += time.perf_counter() - t0
        for r, state in zip(rows, states):
            if state is not None:
                smooth["q"][r], smooth["t"][r] = state.q, state.t
    return online, smooth, 1000.0 * seconds / max(1, len(predictions))


def summary(predictions, q: np.ndarray, t: np.ndarray) -> dict:
    p = predictions
    return metrics.track_summary(q, t, p.q_gt, p.t_gt, p.sequence)


def row(label: str, m: dict) -> str:
    return (f"| {label} | {m['e_t']:.3f} | {m['e_q_deg']:.2f} | {m['e_q_deg_median']:.2f} | {m['e_pose']:.4f} "
            f"| {m['far_pct']:.2f} | {m['jitter_deg']:.3f} |")


def error_structure(predictions) -> str:
    """The per-frame attitude errors' autocorrelation and the centred-average oracle (module
    docstring), as one line of text."""
    p, posed = predictions, np.all(np.isfinite(predictions.poses.q), axis=1)
    q = np.where(posed[:, None], p.poses.q, p.q_gt)
    errors = np.array([quat_to_rotvec(quat_normalize(quat_multiply(quat_inverse(g), e))) for e, g in zip(q, p.q_gt)])
    angles = np.degrees(np.linalg.norm(errors, axis=1))
    near = posed & (angles < 30.0)  # flips and failures are the tracker's other business
    correlations, oracle = {k: [] for k in (1, 5, 10)}, {w: [] for w in (15, 31)}
    for s in np.unique(p.sequence_index):
        sequence_errors, sequence_near = errors[p.sequence_index == s], near[p.sequence_index == s]
        centred = sequence_errors[sequence_near] - sequence_errors[sequence_near].mean(axis=0)
        for k in correlations:
            correlations[k].append((centred[:-k] * centred[k:]).sum(1).mean() / (centred * centred).sum(1).mean())
        kept = np.where(sequence_near[:, None], sequence_errors, 0.0)
        for w in oracle:  # the mean true error of the near frames in a centred window, for each near frame
            window = np.ones(w)
            count = np.convolve(sequence_near.astype(float), window, mode="same")
            summed = np.stack([np.convolve(kept[:, i], window, mode="same") for i in range(3)], axis=1)
            averaged = summed / np.maximum(count, 1.0)[:, None]
            oracle[w].append(np.degrees(np.linalg.norm(averaged[sequence_near], axis=1)))
    mean = angles[posed].mean()
    autocorr = ", ".join(f"{np.mean(v):.2f} at {k}" for k, v in correlations.items())
    averaged = ", ".join(f"{np.concatenate(v).mean():.2f} deg ({np.concatenate(v).mean() / mean:.2f} x) over {w}"
                         for w, v in oracle.items())
    return (f"Per-frame attitude error (annotated crops, the {near.sum()} frames within 30 deg): autocorrelation "
            f"{autocorr} frames; an oracle averaging their true errors over a centred window leaves {averaged} "
            f"frames, against {mean:.2f} deg per frame (all frames, {angles[near].mean():.2f} deg within 30 deg).")


def evaluate_one(checkpoint: str, dataset) -> list[str]:
    """The table rows and crop figures of one checkpoint on one data set."""
    model, cfg = load_model(checkpoint)
    device = torch.device("cpu")
    annotated, _ = predict_split(model, cfg, dataset, "test", device, crop="annotated", progress=False)
    online, smooth, ms = replay(annotated, dataset, cfg)
    tracked_run = track_split(model, cfg, dataset, "test", device, smooth=True, progress=False)
    tracked = tracked_run.predictions
    lines = [row("per-frame, annotated crops", summary(annotated, annotated.poses.q, annotated.poses.t)),
             row("+ tracking (online)", summary(annotated, online["q"], online["t"])),
             row("+ tracking (smoothed)", summary(annotated, smooth["q"], smooth["t"])),
             row("per-frame, crops from the track", summary(tracked, tracked.poses.q, tracked.poses.t)),
             row("+ tracking (online)", summary(tracked, tracked_run.online.q, tracked_run.online.t)),
             row("+ tracking (smoothed)", summary(tracked, tracked_run.smoothed.q, tracked_run.smoothed.t))]
    crops = []
    for label, p in (("annotated", annotated), ("from the track", tracked)):
        fm = metrics.summarize(p.frame_metrics())
        crops.append(f"{label}: PCK@10 {fm['pck10_pred']:.2f} %, median E_q {fm['e_q_deg_median']:.2f} deg")
    lines.append(f"\nCrops: {'; '.join(crops)}. Filter and hypotheses: {ms:.3f} ms per frame (replay, one thread); "
                 f"look-alikes tried: {len(tracked_run.lookalikes)}.")
    lines.append("\n" + error_structure(annotated))
    lines.append("\n" + support_line(tracked, tracked_run.online))
    return lines


def support_line(predictions, online) -> str:
    """How well the online ``supported`` flag (a sure frame supports the track) separates the
    frames to trust, with crops from the track."""
    errors = np.degrees(metrics.rotation_error(online.q, predictions.q_gt))
    supported = online.supported
    far = np.nan_to_num(errors, nan=180.0) > 90.0
    others = f"{100.0 * far[~supported].mean():.1f} %" if (~supported).any() else "none"
    return (f"Online flag `supported` (crops from the track): {100.0 * supported.mean():.1f} % of frames; > 90 deg off "
            f"{100.0 * far[supported].mean():.2f} % of them, {others} of the others.")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--checkpoint", action="append", required=True)
    parser.add_argument("--sets", nargs="+", default=list(SETS), choices=list(SETS))
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    header = ("| poses | E_t (m) | E_q mean (deg) | E_q median (deg) | E_P | > 90 deg off (%) | jitter (deg) |\n"
              "|---|---|---|---|---|---|---|")
    for name in args.sets:
        dataset = dataset_for(args.out, name)
        for checkpoint in args.checkpoint:
            print(f"\n### {checkpoint} on {name} ({sum(len(s) for s in dataset.split('test'))} frames)\n\n{header}", flush=True)
            print("\n".join(evaluate_one(checkpoint, dataset)), flush=True)


if __name__ == "__main__":
    main()
