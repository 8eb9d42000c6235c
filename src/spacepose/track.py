"""``spacepose track``: sequence-level pose, per-frame PnP filtered on SE(3) with look-alike hypotheses.

    spacepose track --checkpoint CK --data DIR --split test --out OUT [--smooth]     # labelled
    spacepose track --checkpoint CK --images DIR --camera camera.json --points points.json --out OUT
    spacepose track --checkpoint CK --video FILE --camera camera.json --points points.json --out OUT

Frames are processed in time order (``spacepose.inference.track``): each frame is cropped where the
track predicts the spacecraft (a whole-image pass when there is no track), posed by PnP, and the
pose, with its look-alikes, goes to the sequence's filter (``spacepose.tracking``). Online by
default: frame t's tracked pose uses no frame after t + the model's look-ahead (printed), over
which it is smoothed (a fixed lag: the network waits for those frames anyway); ``--smooth`` adds
an offline forward-backward (RTS) pass over whole sequences.

Writes to OUT: ``poses.csv`` (the SPARK submission schema plus the filtered angular velocity
wx, wy, wz in deg/s, camera axes, and velocity vx, vy, vz in m/s; the smoothed track with
``--smooth``, the online one in ``poses_online.csv``), ``frame_poses.csv`` (the per-frame PnP poses,
SPARK schema), ``keypoints.csv``; with labels ``metrics.json`` and ``report.md`` (per-frame against
tracked: E_t, E_q mean and median, E_P, frames > 90 deg off, jitter); ``overlay_<sequence>.mp4``
(truth green, estimate pink, body axes) and ``trajectory_<sequence>.png`` for the first sequence.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
from pathlib import Path
from typing import Any

import numpy as np
import torch

from spacepose import __version__, metrics
from spacepose.config import Config, config_to_dict, with_track_overrides
from spacepose.data.records import DataError, Dataset
from spacepose.inference import check_keypoint_count, resolve_device, window_description, with_test_rotations
from spacepose.inference.track import TrackedPoses, TrackRun, track_split
from spacepose.report import (
    PREDICTION_COLUMNS,
    atomic_write_text,
    draw_overlay,
    markdown_table,
    read_rgb,
    write_csv,
    write_json,
    write_keypoints_csv,
    write_predictions,
)
from spacepose.resources import capped_threads
from spacepose.tracking.tracker import sure_frames

TRACK_COLUMNS = PREDICTION_COLUMNS + ("wx_deg_s", "wy_deg_s", "wz_deg_s", "vx", "vy", "vz", "supported")


def write_track_csv(path: Path, run: TrackRun, poses: TrackedPoses) -> None:
    """The SPARK schema plus filtered rates, one row per frame ("nan" where no track), and
    ``supported`` (1 where a sure frame supports the estimate's track, 0 where only unsure ones do)."""
    p = run.predictions
    rows = ([p.filename[i], p.sequence[i], *poses.t[i], *poses.q[i], *np.degrees(poses.w[i]), *poses.v[i],
             int(poses.supported[i])] for i in range(len(p)))
    write_csv(path, TRACK_COLUMNS, rows, digits=10)


def check_time_order(dataset: Dataset, split: str) -> None:
    """DataError naming the sequence when its frames' timestamps do not increase with their numbers."""
    for sequence in dataset.split(split):
        times = [float(f.timestamp) for f in sequence.frames]
        for a, b, frame in zip(times, times[1:], sequence.frames[1:]):
            if not b > a:
                raise DataError(f"sequence {sequence.name}: frame {frame.filename} is at {b} s, not after the "
                                f"previous frame's {a} s; tracking needs frames in time order")


def comparison(run: TrackRun) -> dict[str, dict[str, float]]:
    """Per-frame against tracked (online, and smoothed when run) over the labelled frames."""
    p = run.predictions
    labelled = p.labelled
    rows = {"per-frame": (p.poses.q, p.poses.t)}
    rows["tracked (online)"] = (run.online.q, run.online.t)
    if run.smoothed is not None:
        rows["tracked (smoothed)"] = (run.smoothed.q, run.smoothed.t)
    return {name: metrics.track_summary(q[labelled], t[labelled], p.q_gt[labelled], p.t_gt[labelled], p.sequence[labelled])
            for name, (q, t) in rows.items()}


def report_md(result: dict[str, Any]) -> str:
    """report.md: the comparison table, the look-alikes, the cost of the filter."""
    headers = ["poses", "frames", "E_t (m)", "E_q mean (deg)", "E_q median (deg)", "E_P", "> 90 deg off (%)",
               "jitter (deg)", "no pose (%)"]
    keys = ["frames", "e_t", "e_q_deg", "e_q_deg_median", "e_pose", "far_pct", "jitter_deg", "unposed_pct"]
    rows = [[name] + [m[k] for k in keys] for name, m in result["comparison"].items()]
    tried = ", ".join(f"{entry['angle_deg']:.0f} deg about {entry['rotvec_deg']}, residual {entry['residual_m']:.3f} m"
                      for entry in result["lookalikes"])
    lines = [f"# spacepose track: {result['setup']} on {result['dataset']} / {result['split']}", "",
             f"- Window: {result['window']}", f"- Mode: {result['mode']}",
             f"- Look-alike rotations tried: {len(result['lookalikes'])} ({tried})",
             f"- Filter and hypotheses: {result['filter_ms_per_frame']:.3f} ms per frame",
             f"- Sure frames (keypoints' mean confidence >= track.sure_confidence "
             f"{result['config']['track']['sure_confidence']}): {result['sure_frames_pct']:.1f} %", ""]
    if rows:
        lines += ["Jitter: RMS of the angle between the estimated and the true frame-to-frame rotation.", "",
                  markdown_table(headers, rows, digits=[0, 0, 4, 2, 2, 4, 2, 3, 2]), ""]
    lines += ["Files: `poses.csv` (tracked poses, rates), `frame_poses.csv` (per-frame PnP), `keypoints.csv`, "
              "`metrics.json`, overlay video and trajectory plot of the first sequence."]
    return "\n".join(lines) + "\n"


def write_outputs(out: Path, run: TrackRun, cfg: Config, dataset: Dataset, split: str, info: dict[str, Any]) -> dict:
    """Every output file; returns the metrics.json content."""
    out.mkdir(parents=True, exist_ok=True)
    final = run.smoothed if run.smoothed is not None else run.online
    write_track_csv(out / "poses.csv", run, final)
    if run.smoothed is not None:
        write_track_csv(out / "poses_online.csv", run, run.online)
    write_predictions(out / "frame_poses.csv", run.predictions)
    write_keypoints_csv(out / "keypoints.csv", run.predictions)
    frames = len(run.predictions)
    result = {
        "spacepose_version": __version__,
        "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "setup": info.get("setup") or cfg.name, "checkpoint": info.get("checkpoint"),
        "dataset": str(dataset.root), "split": split, "frames": frames,
        "window": window_description(cfg, dataset.fps), "mode": "online + smoothed" if run.smoothed is not None else "online",
        "lookalikes": [{"rotvec_deg": np.degrees(_rotvec(l.rotation)).round(3).tolist(), "angle_deg": l.angle_deg,
                        "residual_m": l.residual_m} for l in run.lookalikes],
        "filter_ms_per_frame": 1000.0 * run.filter_seconds / max(1, frames),
        "sure_frames_pct": sure_frames_pct(run, cfg),
        "comparison": comparison(run) if run.predictions.labelled.any() else {},
        "config": {"track": config_to_dict(cfg)["track"]},
    }
    first = str(run.predictions.sequence[0]) if frames else None
    if first is not None:
        write_trajectory_plot(out / f"trajectory_{first}.png", run, first)
        result["overlay_video"] = write_overlay_video(out / f"overlay_{first}.mp4", run, dataset, first)
    atomic_write_text(out / "report.md", report_md(result))
    write_json(out / "metrics.json", result)  # last: its presence marks a complete folder
    return result


def sure_frames_pct(run: TrackRun, cfg: Config) -> float:
    """The share (%) of sure frames (``tracking.tracker.sure_frames``): only those re-initialise a track."""
    if not len(run.predictions):
        return 0.0
    return 100.0 * float(sure_frames(run.predictions.confidence, cfg.track).mean())


def _rotvec(rotation: np.ndarray) -> np.ndarray:
    from spacepose.geometry import matrix_to_quat, quat_to_rotvec

    return quat_to_rotvec(matrix_to_quat(rotation))


def write_trajectory_plot(path: Path, run: TrackRun, sequence: str) -> None:
    """Position (x, y, z) and attitude error over time for one sequence: per-frame, tracked, truth."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    from spacepose.report import _save_figure

    p = run.predictions
    rows = np.flatnonzero(p.sequence == sequence)
    frame = p.frame_number[rows]
    final = run.smoothed if run.smoothed is not None else run.online
    fig, axes = plt.subplots(4, 1, figsize=(7.0, 8.0), sharex=True)
    try:
        for axis, name in enumerate("xyz"):
            ax = axes[axis]
            ax.plot(frame, p.poses.t[rows, axis], ".", color="tab:gray", markersize=3, label="per-frame")
            ax.plot(frame, final.t[rows, axis], "-", color="tab:pink", label="tracked")
            if p.labelled[rows].any():
                ax.plot(frame, p.t_gt[rows, axis], "-", color="tab:green", linewidth=1, label="truth")
            ax.set_ylabel(f"t_{name} (m)")
        ax = axes[3]
        if p.labelled[rows].any():
            for q, style, label in ((p.poses.q, ".", "per-frame"), (final.q, "-", "tracked")):
                ax.plot(frame, np.degrees(metrics.rotation_error(q[rows], p.q_gt[rows])), style, markersize=3, label=label)
            ax.set_ylabel("E_q (deg)")
        else:
            ax.plot(frame, np.degrees(np.linalg.norm(final.w[rows], axis=1)), "-", label="tracked |w|")
            ax.set_ylabel("rate (deg/s)")
        ax.set_xlabel("frame")
        axes[0].legend(fontsize=7, loc="best")
        axes[3].legend(fontsize=7, loc="best")
        axes[0].set_title(f"{sequence}: estimated and true trajectory and attitude", fontsize=10)
        _save_figure(fig, path)
    finally:
        plt.close(fig)


def write_overlay_video(path: Path, run: TrackRun, dataset: Dataset, sequence: str, fps: float = 10.0) -> str | None:
    """An MP4 of one sequence's overlays (truth green, tracked estimate pink, body axes); the file
    name written, or None when no video encoder is available (the other outputs stand). Written
    to a partial file first (OpenCV picks the container by its extension), then renamed."""
    import os

    import cv2

    p = run.predictions
    final = run.smoothed if run.smoothed is not None else run.online
    partial = path.with_name(f".{path.stem}.partial{path.suffix}")
    writer = None
    try:
        for i in np.flatnonzero(p.sequence == sequence):
            labelled = bool(p.labelled[i])
            posed = bool(np.all(np.isfinite(final.q[i])))
            overlay = draw_overlay(read_rgb(p.image_paths[i]), dataset.camera, dataset.keypoints_3d, p.keypoints[i],
                                   final.q[i] if posed else None, final.t[i] if posed else None,
                                   p.q_gt[i] if labelled else None, p.t_gt[i] if labelled else None,
                                   caption=f"{sequence} {p.filename[i]} tracked ({final.candidate[i] or 'coasting'})")
            if writer is None:
                writer = cv2.VideoWriter(str(partial), cv2.VideoWriter_fourcc(*"mp4v"), fps, overlay.shape[1::-1])
                if not writer.isOpened():
                    return None
            writer.write(cv2.cvtColor(overlay, cv2.COLOR_RGB2BGR))
        if writer is None:
            return None
        writer.release()
        writer = None
        os.replace(partial, path)
        return path.name
    finally:
        if writer is not None:
            writer.release()
        partial.unlink(missing_ok=True)


# ----------------------------------------------------------------------------------------------
# Command line


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--checkpoint", type=Path, required=True, help="checkpoint file, run folder or zoo:NAME")
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--data", type=Path, help="a labelled dataset folder (neutral, SPADES-RGB or SPARK layout)")
    source.add_argument("--images", type=Path, help="an image sequence: DIR/<sequence>/<file> or a flat folder, in time order")
    source.add_argument("--video", type=Path, help="a video file (read with OpenCV's VideoCapture)")
    parser.add_argument("--split", default="test", help="the split of --data to track (default test)")
    parser.add_argument("--format", default="auto", help="--data format: auto, neutral, spades, spark")
    parser.add_argument("--camera", type=Path, help="camera.json (required with --images and --video)")
    parser.add_argument("--points", type=Path, help="points.json: the model's 3D keypoints (required with --images / --video)")
    parser.add_argument("--fps", type=float, default=None, help="frame rate of --images (default 10) or --video (default: its own)")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--smooth", action="store_true", help="add the offline forward-backward (RTS) pass")
    parser.add_argument("--device", default=None, help="cpu or cuda (default: cuda when available)")
    parser.add_argument("--test-rotations", type=int, choices=(1, 2, 4), default=None,
                        help="test-time quarter turns (default: the config's eval.test_rotations)")
    parser.add_argument("overrides", nargs="*", metavar="track.KEY=VALUE",
                        help="tracker settings (config.TrackConfig), e.g. track.sure_confidence=0.6")


def _unlabelled_dataset(args: argparse.Namespace) -> tuple[Dataset, str]:
    from spacepose.data.folders import FOLDER_FPS, FOLDER_SPLIT, extract_video_frames, first_image, image_folder_dataset, video_fps
    from spacepose.data.table import read_camera_json, read_dataset_points, read_image_size

    if args.camera is None or args.points is None:
        raise DataError("--images and --video need --camera camera.json and --points points.json")
    images, fps = args.images, args.fps or FOLDER_FPS
    if args.video is not None:
        fps = args.fps or video_fps(args.video) or FOLDER_FPS
        images = extract_video_frames(args.video, args.out / "frames")
    if not Path(images).is_dir():
        raise DataError(f"--images {images}: folder not found")
    keypoints_3d, names, ratio = read_dataset_points(args.points, "multiply")  # track_dataset turns it to the model's
    first = first_image(Path(images))
    camera = read_camera_json(args.camera, default_size=read_image_size(first) if first else None)
    dataset = image_folder_dataset(images, camera, keypoints_3d, names, fps=fps)
    return dataclasses.replace(dataset, mockup_scale_ratio=ratio, mockup_scale="multiply"), FOLDER_SPLIT


def track_dataset(checkpoint: Path | str, dataset: Dataset, split: str, out: Path, smooth: bool = False,
                  device: str | None = None, test_rotations: int | None = None, setup: str | None = None,
                  progress: bool = True, overrides: list[str] | None = None) -> dict:
    """Track a split of a loaded dataset with a checkpoint and write every output to ``out``
    (checked first: keypoint count, split, time order); ``overrides``: ``track.key=value`` settings
    over the checkpoint's. Returns the metrics.json content."""
    from spacepose.checkpoint import CheckpointError, load_model

    torch_device = resolve_device(device)
    try:
        model, cfg = load_model(checkpoint, torch_device)
    except CheckpointError as exc:
        raise DataError(str(exc)) from None
    cfg = with_track_overrides(with_test_rotations(cfg, test_rotations), overrides or [])
    if split not in dataset.splits:
        raise DataError(f"--split {split}: {dataset.root} has splits {', '.join(dataset.splits)}")
    check_keypoint_count(dataset, cfg, checkpoint)
    dataset = dataset.with_mockup_scale(cfg.data.mockup_scale)  # points.json read as the model was trained
    check_time_order(dataset, split)
    if cfg.train.threads > 0 and torch_device.type == "cpu":
        torch.set_num_threads(capped_threads(cfg.train.threads))
    if progress:
        print(f"spacepose track: {window_description(cfg, dataset.fps)}; "
              f"{'online + offline smoothing' if smooth else 'online'}", flush=True)
    run_result = track_split(model, cfg, dataset, split, torch_device, smooth=smooth, progress=progress)
    return write_outputs(out, run_result, cfg, dataset, split, {"checkpoint": str(checkpoint), "setup": setup})


def run(args: argparse.Namespace) -> int:
    from spacepose.data import load_dataset

    if args.data is not None:
        dataset = load_dataset(args.data, format=args.format, camera=args.camera, points=args.points)
        split = args.split
    else:
        dataset, split = _unlabelled_dataset(args)
    result = track_dataset(args.checkpoint, dataset, split, args.out, smooth=args.smooth, device=args.device,
                           test_rotations=args.test_rotations, overrides=args.overrides)
    for name, row in result["comparison"].items():
        print(f"  {name:20s} E_t {row['e_t']:.4f} m  E_q {row['e_q_deg']:.2f} / {row['e_q_deg_median']:.2f} deg "
              f"(mean / median)  > 90 deg {row['far_pct']:.2f} %  jitter {row['jitter_deg']:.3f} deg")
    print(f"spacepose track: {result['frames']} frames; filter {result['filter_ms_per_frame']:.3f} ms/frame; "
          f"report {args.out / 'report.md'}")
    sure = result["config"]["track"]["sure_confidence"]
    if result["frames"] and result["sure_frames_pct"] < 50.0:
        print(f"note: only {result['sure_frames_pct']:.0f} % of frames reach track.sure_confidence {sure}; an "
              f"unsure frame never re-initialises a track (it waits track.max_coast frames): for a model this "
              f"unsure, consider track.sure_confidence below {sure}")
    return 0
