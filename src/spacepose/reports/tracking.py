"""What ``spacepose track`` writes (``write_outputs``): ``poses.csv`` (the SPARK submission schema
plus the filtered angular velocity wx, wy, wz in deg/s, camera axes, velocity vx, vy, vz in m/s
and ``supported``; the smoothed track with smoothing, the online one then in ``poses_online.csv``),
``frame_poses.csv`` (the per-frame PnP poses, SPARK schema), ``keypoints.csv``; with labels the
per-frame against tracked comparison (E_t, E_q mean and median, E_P, frames > 90 deg off, jitter)
in ``metrics.json`` and ``report.md``; ``overlay_<sequence>.mp4`` (truth green, estimate pink,
body axes) and ``trajectory_<sequence>.png`` for the first sequence. metrics.json is written last:
its presence marks a complete folder.
"""

from __future__ import annotations

import datetime
import os
from pathlib import Path
from typing import Any

import numpy as np

from spacepose import __version__, metrics
from spacepose.atomic import atomic_write_text
from spacepose.config import Config, config_to_dict
from spacepose.data.records import Dataset
from spacepose.geometry import matrix_to_quat, quat_to_rotvec
from spacepose.inference import window_description
from spacepose.inference.track import TrackedPoses, TrackRun
from spacepose.reports.figures import draw_overlay, read_rgb, save_figure
from spacepose.reports.files import (
    PREDICTION_COLUMNS,
    write_csv,
    write_json,
    write_keypoints_csv,
    write_predictions,
)
from spacepose.reports.tables import markdown_table
from spacepose.tracking.tracker import sure_frames

TRACK_COLUMNS = PREDICTION_COLUMNS + ("wx_deg_s", "wy_deg_s", "wz_deg_s", "vx", "vy", "vz", "supported")


def write_track_csv(path: Path, run: TrackRun, poses: TrackedPoses) -> None:
    """The SPARK schema plus filtered rates, one row per frame ("nan" where no track), and
    ``supported`` (1 where a sure frame supports the estimate's track, 0 where only unsure ones do)."""
    p = run.predictions
    rows = ([p.filename[i], p.sequence[i], *poses.t[i], *poses.q[i], *np.degrees(poses.w[i]), *poses.v[i],
             int(poses.supported[i])] for i in range(len(p)))
    write_csv(path, TRACK_COLUMNS, rows, digits=10)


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
    return quat_to_rotvec(matrix_to_quat(rotation))


def write_trajectory_plot(path: Path, run: TrackRun, sequence: str) -> None:
    """Position (x, y, z) and attitude error over time for one sequence: per-frame, tracked, truth."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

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
        save_figure(fig, path)
    finally:
        plt.close(fig)


def write_overlay_video(path: Path, run: TrackRun, dataset: Dataset, sequence: str, fps: float = 10.0) -> str | None:
    """An MP4 of one sequence's overlays (truth green, tracked estimate pink, body axes); the file
    name written, or None when no video encoder is available (the other outputs stand). Written
    to a partial file first (OpenCV picks the container by its extension), then renamed."""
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

