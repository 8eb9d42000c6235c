"""Everything ``spacepose evaluate`` writes for one evaluation (``write_evaluation``): metrics.json,
report.md (header, metrics, per-sequence, per-distance and filtering tables, overlays, the files
written), predictions.csv (SPARK submission schema), keypoints.csv, per_sequence.csv,
per_sequence_pck.png (the paper's Figure 4), pck_filtering.csv (Table 3), by_distance.csv and
overlays/*.png (Figure 3). Without labels only predictions, keypoints, overlays, report.md and
metrics.json (with the note that no metrics could be computed) are written; metrics.json last,
its presence marking a complete folder."""

from __future__ import annotations

import datetime
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from spacepose import __version__, metrics
from spacepose.atomic import atomic_write_text
from spacepose.config import Config, config_to_dict
from spacepose.data.records import Dataset
from spacepose.inference import Predictions, quarter_turns, window_description
from spacepose.reports.figures import (
    draw_overlay,
    plot_per_sequence_pck,
    read_rgb,
    write_png,
)
from spacepose.reports.files import (
    write_dict_rows,
    write_json,
    write_keypoints_csv,
    write_predictions,
)
from spacepose.reports.tables import format_number, markdown_table


def _main_table(summary: dict[str, Any]) -> str:
    """The paper's Table 1 layout, one row per PCK normalisation."""
    rows = []
    for norm, label in (("pred", "predicted-keypoint box (the paper)"), ("gt", "ground-truth keypoint box")):
        rows.append(
            [
                label,
                summary.get(f"pck10_{norm}"),
                summary.get(f"pck5_{norm}"),
                summary.get(f"pck1_{norm}"),
                summary.get("e_t"),
                summary.get("e_q_deg"),
                summary.get("e_pose"),
            ]
        )
    return markdown_table(
        ["PCK normalisation", "PCK@10 (%)", "PCK@5 (%)", "PCK@1 (%)", "E_t (m)", "E_q (deg)", "E_P"],
        rows,
        digits=[0, 2, 2, 2, 4, 2, 4],
    )


def _pose_table(summary: dict[str, Any], failure_reasons: dict[str, int]) -> str:
    reasons = ", ".join(f"{k}: {v}" for k, v in sorted(failure_reasons.items())) or "none"
    rows = [
        ["E_t mean / median (m)", f"{format_number(summary.get('e_t'), 4)} / {format_number(summary.get('e_t_median'), 4)}"],
        ["E_t / ‖t‖ mean", format_number(summary.get("e_t_rel"), 5)],
        [
            "E_q mean / median (deg)",
            f"{format_number(summary.get('e_q_deg'), 3)} / {format_number(summary.get('e_q_deg_median'), 3)}",
        ],
        ["E_q mean (rad)", format_number(summary.get("e_q_rad"), 5)],
        ["E_P", format_number(summary.get("e_pose"), 5)],
        [
            "all frames, a failure at 180 deg and E_t = ‖t‖: E_t / E_q mean / E_q median / E_P",
            f"{format_number(summary.get('e_t_all'), 4)} / {format_number(summary.get('e_q_deg_all'), 3)} / "
            f"{format_number(summary.get('e_q_deg_median_all'), 3)} / {format_number(summary.get('e_pose_all'), 5)}",
        ],
        ["SPEED+ score, no thresholds (= E_P)", format_number(summary.get("speed_score"), 5)],
        ["SPEED+ score, with precision thresholds", format_number(summary.get("speed_score_thresholded"), 5)],
        [
            "PnP failures",
            f"{summary.get('pose_failures', 0)} of {summary.get('frames', 0)} "
            f"({format_number(100.0 * float(summary.get('failure_rate') or 0.0), 2)} %); {reasons}",
        ],
    ]
    return markdown_table(["quantity", "value"], rows)


_HEADER_LINES = (
    ("setup", "Setup (config)"),
    ("checkpoint", "Checkpoint"),
    ("dataset", "Dataset"),
    ("format", "Format / source"),
    ("split", "Split"),
    ("sequences", "Sequences"),
    ("frames", "Frames evaluated"),
    ("views", "Network views"),
    ("window", "Temporal window"),
    ("camera", "Camera used for PnP"),
    ("created", "Written"),
)


def _header_section(info: dict[str, Any], notes: list[str]) -> list[str]:
    lines = [f"# {info.get('title', 'spacepose evaluation')}", ""]
    lines += [f"- {label}: {info[key]}" for key, label in _HEADER_LINES if key in info]
    lines.append("")
    for note in notes:
        lines += [f"> **Note.** {note}", ""]
    return lines


def _summary_section(summary: dict[str, Any] | None, failure_reasons: dict[str, int]) -> list[str]:
    if summary is None:
        failed = sum(failure_reasons.values())
        reasons = ", ".join(f"{k}: {v}" for k, v in sorted(failure_reasons.items())) or "none"
        return ["## Predictions", "", f"PnP found no pose for {failed} frames ({reasons}).", ""]
    return [
        "## Keypoints and pose",
        "",
        "PCK@k counts a labelled keypoint as correct when its error is below k % of the diagonal of a",
        "keypoint bounding box: the box of the predicted keypoints (as the paper states) or of the",
        "ground-truth keypoints (common practice). PCK is pooled over all labelled keypoints; pose",
        "errors are means over the frames with a pose (PnP failures are counted separately).",
        "",
        _main_table(summary),
        "",
        "Mean of per-frame PCK@10: "
        f"{format_number(summary.get('pck10_pred_frame_mean'), 2)} % (predicted box), "
        f"{format_number(summary.get('pck10_gt_frame_mean'), 2)} % (ground-truth box).",
        "",
        "## Pose errors",
        "",
        _pose_table(summary, failure_reasons),
        "",
    ]


def _rows_table(rows: list[dict[str, Any]], columns: list[tuple[str, str, int]]) -> str:
    """A markdown table of dict rows; columns: (key, header, digits)."""
    return markdown_table([h for _, h, _ in columns], [[r[k] for k, _, _ in columns] for r in rows],
                          digits=[d for _, _, d in columns])


def _sequence_section(rows: list[dict[str, Any]]) -> list[str]:
    columns = [("sequence", "sequence", 0), ("frames", "frames", 0), ("pck10_pred", "PCK@10 pred (%)", 2),
               ("pck10_gt", "PCK@10 gt (%)", 2), ("pck5_pred", "PCK@5 pred (%)", 2), ("e_t", "E_t (m)", 4),
               ("e_q_deg", "E_q (deg)", 2), ("e_pose", "E_P", 4), ("pose_failures", "failures", 0)]
    return ["## Per-sequence PCK@10 (the paper's Figure 4)", "", "![per-sequence PCK@10](per_sequence_pck.png)", "",
            _rows_table(rows, columns), ""]


def _filtering_section(rows: list[dict[str, Any]]) -> list[str]:
    columns = [("setup", "Setup", 0), ("data_pct", "Data (%)", 2), ("frames", "frames", 0), ("pck10", "PCK@10 (%)", 2),
               ("e_t", "E_t (m)", 4), ("e_q_deg", "E_q (deg)", 2), ("e_pose", "E_P", 4)]
    return ["## PCK filtering (the paper's Table 3)", "",
            "Metrics on the frames whose per-frame PCK@10 (predicted-keypoint box) exceeds a threshold.", "",
            _rows_table(rows, columns), ""]


def _distance_section(rows: list[dict[str, Any]]) -> list[str]:
    columns = [("bin", "bin", 0), ("range_m", "range (m)", 0), ("frames", "frames", 0), ("data_pct", "Data (%)", 2),
               ("pck10_pred", "PCK@10 pred (%)", 2), ("pck10_gt", "PCK@10 gt (%)", 2), ("e_t", "E_t (m)", 4),
               ("e_t_rel", "E_t/‖t‖", 5), ("e_q_deg", "E_q (deg)", 2), ("e_pose", "E_P", 4),
               ("failure_rate", "failure rate", 3)]
    return ["## Errors against distance", "", "Bins of the ground-truth range ‖t‖ in metres.", "",
            _rows_table(rows, columns), ""]


def _overlay_section(overlay_files: list[str]) -> list[str]:
    lines = [
        "## Qualitative results (the paper's Figure 3)",
        "",
        "Ground truth in green, the estimate in pink: the projected box of the 3D keypoints, the body",
        "axes and the keypoints (dots: ground truth, rings where occluded; crosses: predictions, tilted where",
        "PnP rejected them).",
        "",
    ]
    return lines + [f"![{Path(f).stem}]({f})" for f in overlay_files] + [""]


def _files_section(with_tables: bool, with_overlays: bool) -> list[str]:
    lines = [
        "## Files",
        "",
        "- `metrics.json`: every number above, with dataset, split and checkpoint",
        "- `predictions.csv`: poses in the SPARK submission schema (nan where PnP failed)",
        "- `keypoints.csv`: predicted keypoints (image px), confidences and PnP inliers per frame",
    ]
    if with_tables:
        lines += [
            "- `per_sequence.csv`, `per_sequence_pck.png`: per-sequence metrics",
            "- `pck_filtering.csv`: the PCK filtering table",
            "- `by_distance.csv`: errors against distance",
        ]
    if with_overlays:
        lines.append("- `overlays/`: qualitative overlays")
    return lines


def evaluation_report_md(
    info: dict[str, Any],
    summary: dict[str, Any] | None,
    failure_reasons: dict[str, int],
    sequence_rows: list[dict[str, Any]],
    filtering_rows: list[dict[str, Any]],
    distance_rows: list[dict[str, Any]],
    overlay_files: list[str],
    notes: list[str],
) -> str:
    """The text of report.md: every table in markdown, the figures linked by relative path.

    info: {"title", "checkpoint", "setup", "dataset", "format", "source", "split", "frames",
    "sequences", "views", "camera", "created"}; summary: ``metrics.summarize`` output (None when there are no
    labels); the row lists as written to the CSV files; overlay_files: paths relative to report.md.
    """
    lines = _header_section(info, notes) + _summary_section(summary, failure_reasons)
    if sequence_rows:
        lines += _sequence_section(sequence_rows)
    if filtering_rows:
        lines += _filtering_section(filtering_rows)
    if distance_rows:
        lines += _distance_section(distance_rows)
    if overlay_files:
        lines += _overlay_section(overlay_files)
    lines += _files_section(bool(sequence_rows), bool(overlay_files))
    return "\n".join(lines) + "\n"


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

