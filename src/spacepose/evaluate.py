"""``spacepose evaluate``: a checkpoint on a dataset split -> metrics, tables, plots and overlays.

Works for any reader's dataset (neutral, SPADES-RGB, SPARK-2024): a model trained on one can be
tested on another without fine-tuning, as the paper does; PnP always uses the evaluated dataset's
own camera (K and distortion). The dataset's 3D keypoints must match the checkpoint's count.

Protocol. Every frame of the split is a target (neighbours at the config's gap, clamped at the
sequence edges). Crops come from the annotated boxes, as in the paper (``crop="annotated"``: the
frame's bbox, else the box of its ground-truth keypoints), or from tracking (``crop="tracked"``,
``spacepose.inference.predict_tracked``), which is also used when a split has neither poses nor
boxes. Keypoints are decoded with the config's codec, mapped back to image px through the crop
affine and handed to PnP (``spacepose.pose``); metrics are in ``spacepose.metrics``.

Files written to the output folder (each atomically, temp file + rename):
metrics.json, report.md, predictions.csv (SPARK submission schema), keypoints.csv,
per_sequence.csv, per_sequence_pck.png (Figure 4), pck_filtering.csv (Table 3), by_distance.csv
and overlays/*.png (Figure 3). Without labels only predictions, keypoints, overlays, report.md and
metrics.json (with the note that no metrics could be computed) are written.
"""

from __future__ import annotations

import argparse
import datetime
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from spacepose import __version__, metrics
from spacepose.config import Config, ConfigError, config_to_dict
from spacepose.data.records import Dataset, DataError
from spacepose.inference import (
    CROP_MODES,
    Predictions,
    check_keypoint_count,
    predict_split,
    quarter_turns,
    resolve_device,
    window_description,
    with_test_rotations,
)
from spacepose.resources import capped_threads
from spacepose.report import (
    atomic_write_text,
    draw_overlay,
    evaluation_report_md,
    plot_per_sequence_pck,
    read_rgb,
    write_dict_rows,
    write_json,
    write_keypoints_csv,
    write_png,
    write_predictions,
)

__all__ = ["evaluate_checkpoint", "evaluate_model", "write_evaluation"]

SEQUENCE_COLUMNS = (
    "frames", "labelled_frames", "pose_failures", "failure_rate",
    "pck1_pred", "pck5_pred", "pck10_pred", "pck1_gt", "pck5_gt", "pck10_gt",
    "e_t", "e_t_rel", "e_q_deg", "e_q_rad", "e_pose", "speed_score", "speed_score_thresholded",
)


def _overlay_indices(predictions: Predictions, count: int) -> np.ndarray:
    if count <= 0 or len(predictions) == 0:
        return np.zeros(0, dtype=np.int64)
    return np.unique(np.linspace(0, len(predictions) - 1, min(count, len(predictions))).round().astype(np.int64))


def write_overlays(out_dir: Path, predictions: Predictions, dataset: Dataset, errors: metrics.PoseErrors | None, count: int) -> list[str]:
    """Figure 3 overlays of ``count`` evenly spaced frames; returns paths relative to ``out_dir``."""
    written = []
    poses = predictions.poses
    for rank, f in enumerate(_overlay_indices(predictions, count)):
        image = read_rgb(predictions.image_paths[f])
        labelled = bool(predictions.labelled[f])
        caption = f"{predictions.sequence[f]} {predictions.filename[f]}"
        if poses is not None and not poses.success[f]:
            caption += f"  PnP failed: {poses.reasons[f]}"
        elif errors is not None and labelled:
            caption += f"  E_t {errors.e_t[f]:.3f} m  E_q {errors.e_q_deg[f]:.2f} deg"
        overlay = draw_overlay(
            image,
            dataset.camera,
            dataset.keypoints_3d,
            predictions.keypoints[f],
            poses.q[f] if poses is not None else None,
            poses.t[f] if poses is not None else None,
            predictions.q_gt[f] if labelled else None,
            predictions.t_gt[f] if labelled else None,
            predictions.gt_keypoints[f] if predictions.visibility[f].any() else None,
            poses.inliers[f] if poses is not None else None,
            caption,
            predictions.visibility[f],
        )
        name = f"overlays/{rank:03d}_{predictions.sequence[f]}_{Path(str(predictions.filename[f])).stem}.png"
        write_png(out_dir / name, overlay)
        written.append(name)
    return written


def _views_line(test_rotations: int) -> str:
    if test_rotations == 1:
        return "one per crop"
    turns = ", ".join(str(90 * k) for k in quarter_turns(test_rotations))
    return f"{test_rotations} turns of each crop ({turns} deg), heatmaps averaged (eval.test_rotations)"


def _camera_info(dataset: Dataset) -> dict[str, Any]:
    cam = dataset.camera
    return {"K": np.asarray(cam.K).tolist(), "dist": np.asarray(cam.dist).ravel().tolist(), "width": cam.width, "height": cam.height}


@dataclass
class MetricTables:
    """The metrics of an evaluation: the summary (None without labels), Figure 4's per-sequence
    rows, Table 3's PCK-filtering rows, the range bins, and notes for the report."""

    summary: dict[str, Any] | None
    errors: metrics.PoseErrors  # every frame's, labelled or not (NaN where unlabelled)
    sequence_rows: list[dict[str, Any]]
    filtering_rows: list[dict[str, Any]]
    distance_rows: list[dict[str, Any]]
    notes: list[str]
    labelled_frames: int


def metric_tables(predictions: Predictions, dataset: Dataset, split: str,
                  distance_edges: tuple[float, ...]) -> MetricTables:
    """Every table of the report over the labelled frames of ``predictions``."""
    fm_all = predictions.frame_metrics()
    labelled = fm_all.has_pose
    tables = MetricTables(None, fm_all.errors, [], [], [], [], int(labelled.sum()))
    if not labelled.any():
        tables.notes.append(
            f"Split '{split}' of {dataset.root} has no pose labels: predictions.csv and keypoints.csv were "
            "written, but no metrics could be computed."
        )
        return tables
    if not labelled.all():
        tables.notes.append(f"Metrics are over the {int(labelled.sum())} labelled frames of {len(predictions)}; "
                            "the others have predictions only.")
    fm = fm_all.subset(labelled)
    tables.summary = metrics.summarize(fm)
    tables.sequence_rows = [{"sequence": name, **{k: row[k] for k in SEQUENCE_COLUMNS}}
                            for name, row in metrics.per_sequence(fm)]
    tables.filtering_rows = metrics.pck_filtering(fm)
    tables.distance_rows = metrics.by_distance(fm, distance_edges)
    return tables


def _write_tables(out_dir: Path, tables: MetricTables, setup: str, split: str) -> None:
    """per_sequence.csv, per_sequence_pck.png (Figure 4), pck_filtering.csv (Table 3), by_distance.csv."""
    rows = tables.sequence_rows
    write_dict_rows(out_dir / "per_sequence.csv", rows)
    plot_per_sequence_pck([r["sequence"] for r in rows], [r["pck10_pred"] for r in rows],
                          out_dir / "per_sequence_pck.png", title=f"{setup}: per-sequence PCK@10 on {split}")
    write_dict_rows(out_dir / "pck_filtering.csv", tables.filtering_rows)
    write_dict_rows(out_dir / "by_distance.csv", tables.distance_rows)


def _metrics_record(predictions: Predictions, tables: MetricTables, dataset: Dataset, split: str, cfg: Config,
                    info: dict[str, Any], setup: str, distance_edges: tuple[float, ...]) -> dict[str, Any]:
    """The content of metrics.json."""
    frames = len(predictions)
    poses = predictions.poses
    failures = int((~poses.success).sum()) if poses is not None else frames
    return {
        "spacepose_version": __version__,
        "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "setup": setup,
        "checkpoint": str(info.get("checkpoint")) if info.get("checkpoint") else None,
        "dataset": {
            "root": str(dataset.root),
            "source": dataset.source,
            "format": info.get("format"),
            "split": split,
            "sequences": len(dict.fromkeys(predictions.sequence.tolist())),
            "frames_in_split": sum(len(s) for s in dataset.split(split)),
            "num_keypoints": dataset.num_keypoints,
            "camera": _camera_info(dataset),
        },
        "evaluation": {
            "frames": frames,
            "labelled_frames": tables.labelled_frames,
            "crop": info.get("crop", "annotated"),
            "limit_frames": info.get("limit_frames"),
            "device": info.get("device"),
            "gap": cfg.data.gap,
            "offsets": list(cfg.data.neighbour_offsets) if cfg.model.motion_aware else [],
            "look_ahead_frames": cfg.data.look_ahead if cfg.model.motion_aware else 0,
            "look_ahead_s": (cfg.data.look_ahead if cfg.model.motion_aware else 0) / dataset.fps if dataset.fps else None,
            "window": window_description(cfg, dataset.fps),
            "input_size": list(cfg.data.input_size),
            "decode": cfg.data.heatmap.decode,
            "pnp": config_to_dict(cfg)["eval"],
            "distance_edges_m": list(distance_edges),
            "pck_normalisations": {
                "pred": "diagonal of the box of the predicted keypoints (the paper)",
                "gt": "diagonal of the box of the ground-truth keypoints (common practice)",
            },
        },
        "labelled": tables.summary is not None,
        "notes": tables.notes,
        "metrics": tables.summary if tables.summary is not None else {},
        "failures": {"count": failures, "rate": failures / frames if frames else float("nan"),
                     "reasons": poses.failure_counts() if poses is not None else {}},
        "config": config_to_dict(cfg),
    }


def _report_header(result: dict[str, Any], dataset: Dataset, cfg: Config, info: dict[str, Any]) -> dict[str, Any]:
    """The lines at the top of report.md."""
    setup, split, camera = result["setup"], result["dataset"]["split"], dataset.camera
    return {
        "title": f"spacepose evaluation: {setup} on {Path(str(dataset.root)).name} / {split}",
        "setup": setup if setup == cfg.name else f"{setup} (config {cfg.name})",
        "checkpoint": result["checkpoint"] or "(in memory)",
        "dataset": str(dataset.root),
        "format": f"{info['format']} / {dataset.source}" if info.get("format") else dataset.source,
        "split": split,
        "sequences": result["dataset"]["sequences"],
        "frames": f"{result['evaluation']['frames']} of {result['dataset']['frames_in_split']} "
                  f"({result['evaluation']['crop']} crops)",
        "views": _views_line(cfg.eval.test_rotations),
        "window": result["evaluation"]["window"],
        "camera": (
            f"{camera.width}x{camera.height}, fx {camera.K[0, 0]:.2f}, fy {camera.K[1, 1]:.2f}, "
            f"cx {camera.K[0, 2]:.2f}, cy {camera.K[1, 2]:.2f}, "
            f"distortion {np.round(np.asarray(camera.dist).ravel(), 6).tolist() or 'none'}"
        ),
        "created": result["created"],
    }


def write_evaluation(
    out_dir: Path,
    predictions: Predictions,
    dataset: Dataset,
    split: str,
    cfg: Config,
    info: dict[str, Any] | None = None,
    overlays: int = 12,
    distance_edges: tuple[float, ...] = metrics.DISTANCE_EDGES,
) -> dict[str, Any]:
    """Write every report file of one evaluation into ``out_dir``; returns the metrics.json content."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    info = dict(info or {})
    setup = str(info.get("setup") or cfg.name)  # the row name `spacepose compare` shows
    write_predictions(out_dir / "predictions.csv", predictions)
    write_keypoints_csv(out_dir / "keypoints.csv", predictions)
    tables = metric_tables(predictions, dataset, split, distance_edges)
    if tables.summary is not None:
        _write_tables(out_dir, tables, setup, split)
    if info.get("crop") == "tracked":
        tables.notes.append("Crops were tracked from the model's own predictions, not taken from annotated boxes.")
    overlay_files = write_overlays(out_dir, predictions, dataset, tables.errors, overlays)
    result = _metrics_record(predictions, tables, dataset, split, cfg, info, setup, distance_edges)
    report = evaluation_report_md(
        _report_header(result, dataset, cfg, info), tables.summary, result["failures"]["reasons"],
        tables.sequence_rows, tables.filtering_rows, tables.distance_rows, overlay_files, tables.notes,
    )
    atomic_write_text(out_dir / "report.md", report)
    # metrics.json last: its presence marks a complete report folder.
    write_json(out_dir / "metrics.json", result)
    return result


def evaluate_model(
    model: torch.nn.Module,
    cfg: Config,
    dataset: Dataset,
    split: str,
    out_dir: Path,
    device: torch.device | str | None = None,
    batch_size: int | None = None,
    limit_frames: int | None = None,
    overlays: int = 12,
    crop: str = "annotated",
    distance_edges: tuple[float, ...] = metrics.DISTANCE_EDGES,
    info: dict[str, Any] | None = None,
    workers: int | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Evaluate an in-memory model on ``dataset.split(split)`` and write the report to ``out_dir``.

    Returns the content of metrics.json. ``info`` may carry "checkpoint", "format" and "setup" (the
    row name in reports and ``spacepose compare``; default the config's name).
    """
    device = device if isinstance(device, torch.device) else resolve_device(device)
    check_keypoint_count(dataset, cfg, (info or {}).get("checkpoint", "(in memory)"))
    dataset = dataset.with_mockup_scale(cfg.data.mockup_scale)  # points.json read as the model was trained
    model = model.to(device).eval()
    predictions, crop_used = predict_split(model, cfg, dataset, split, device, crop, batch_size, limit_frames, workers, progress)
    info = {**(info or {}), "crop": crop_used, "limit_frames": limit_frames, "device": str(device)}
    return write_evaluation(out_dir, predictions, dataset, split, cfg, info, overlays, distance_edges)


def evaluate_checkpoint(
    checkpoint: Path | str,
    data: Path | str,
    out_dir: Path | str,
    split: str = "test",
    format: str = "auto",
    camera: Path | None = None,
    points: Path | None = None,
    device: str | None = None,
    batch_size: int | None = None,
    limit_frames: int | None = None,
    overlays: int = 12,
    crop: str = "annotated",
    distance_edges: tuple[float, ...] = metrics.DISTANCE_EDGES,
    workers: int | None = None,
    progress: bool = True,
    test_rotations: int | None = None,
    splits: Path | None = None,
) -> dict[str, Any]:
    """Load a checkpoint and a dataset, then ``evaluate_model``; returns the metrics.json content.

    ``test_rotations`` overrides the checkpoint config's ``eval.test_rotations`` (None: keep it).
    ``splits``: a folder of ``<split>.txt`` sequence lists regrouping the dataset's sequences (e.g.
    SPARK's real and synthetic ones, docs/datasets.md). points.json is read under the checkpoint
    config's ``data.mockup_scale``.
    """
    from spacepose.checkpoint import CheckpointError, load_model
    from spacepose.data import detect_format, load_dataset

    torch_device = resolve_device(device)
    try:
        model, cfg = load_model(Path(checkpoint), torch_device)
    except CheckpointError as exc:
        raise DataError(str(exc)) from None
    cfg = with_test_rotations(cfg, test_rotations)
    resolved_format = detect_format(Path(data)) if format == "auto" else format
    dataset = load_dataset(data, format=resolved_format, camera=camera, points=points, splits=splits,
                           mockup_scale=cfg.data.mockup_scale)
    if cfg.train.threads > 0 and torch_device.type == "cpu":
        torch.set_num_threads(capped_threads(cfg.train.threads))
    return evaluate_model(
        model, cfg, dataset, split, Path(out_dir), torch_device, batch_size, limit_frames, overlays, crop,
        distance_edges, info={"checkpoint": str(checkpoint), "format": resolved_format}, workers=workers, progress=progress,
    )


def _summary_lines(result: dict[str, Any], out_dir: Path) -> list[str]:
    m = result["metrics"]
    lines = [f"spacepose evaluate: {result['evaluation']['frames']} frames of {result['dataset']['root']} / {result['dataset']['split']}"]
    lines.append(f"  window: {result['evaluation']['window']}")
    for note in result["notes"]:
        lines.append(f"note: {note}")
    if m:
        lines.append(
            f"  PCK@10/5/1 {m['pck10_pred']:.2f} / {m['pck5_pred']:.2f} / {m['pck1_pred']:.2f} % (predicted box), "
            f"{m['pck10_gt']:.2f} / {m['pck5_gt']:.2f} / {m['pck1_gt']:.2f} % (ground-truth box)"
        )
        lines.append(
            f"  E_t {m['e_t']:.4f} m  E_q {m['e_q_deg']:.3f} deg  E_P {m['e_pose']:.4f}  "
            f"SPEED+ {m['speed_score_thresholded']:.4f} (thresholded)"
        )
    lines.append(f"  PnP failures: {result['failures']['count']} ({100 * (result['failures']['rate'] or 0):.2f} %)")
    lines.append(f"  report: {out_dir / 'report.md'}")
    return lines


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--checkpoint", type=Path, required=True, help="checkpoint file or run folder (best.pt, else last.pt)")
    parser.add_argument("--data", type=Path, required=True, help="dataset folder")
    parser.add_argument("--format", default="auto", help="auto, neutral, spark or spades")
    parser.add_argument("--split", default="test", help="split to evaluate (default test)")
    parser.add_argument("--splits", type=Path, default=None,
                        help="folder of <split>.txt sequence lists regrouping the sequences (e.g. real.txt, syn.txt)")
    parser.add_argument("--out", type=Path, required=True, help="output folder for the report")
    parser.add_argument("--camera", type=Path, default=None, help="camera.json overriding the dataset's")
    parser.add_argument("--points", type=Path, default=None, help="points.json overriding (or, for SPARK, supplying) the 3D keypoints")
    parser.add_argument("--device", default=None, help="cpu or cuda (default: cuda when available)")
    parser.add_argument("--batch-size", type=int, default=None, help="default: the config's eval.batch_size")
    parser.add_argument("--limit-frames", type=int, default=None, help="evaluate about N evenly spaced frames")
    parser.add_argument("--overlays", type=int, default=12, help="number of qualitative overlays (0: none)")
    parser.add_argument("--crop", choices=CROP_MODES, default="annotated",
                        help="crops from annotated boxes (the paper) or tracked from the model's predictions")
    parser.add_argument("--distance-bins", type=float, nargs="+", default=list(metrics.DISTANCE_EDGES),
                        metavar="M", help="range bin edges in metres (default 5 8: close < 5 <= mid < 8 <= far)")
    parser.add_argument("--workers", type=int, default=None, help="DataLoader workers (default: the config's data.workers)")
    parser.add_argument("--test-rotations", type=int, choices=(1, 2, 4), default=None,
                        help="average the heatmaps over this many quarter turns of each crop "
                             "(default: the config's eval.test_rotations)")


def run(args: argparse.Namespace) -> int:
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
        test_rotations=args.test_rotations, splits=args.splits,
    )
    print("\n".join(_summary_lines(result, Path(args.out))))
    return 0
