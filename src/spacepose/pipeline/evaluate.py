"""``spacepose evaluate``: a checkpoint on a dataset split -> metrics, tables, plots and overlays.

Works for any reader's dataset (neutral, SPADES-RGB, SPARK-2024): a model trained on one can be
tested on another without fine-tuning, as the paper does; PnP always uses the evaluated dataset's
own camera (K and distortion). The dataset's 3D keypoints must match the checkpoint's count.

Protocol. Every frame of the split is a target (neighbours at the config's gap, clamped at the
sequence edges). Crops come from the annotated boxes, as in the paper (``crop="annotated"``: the
frame's bbox, else the box of its ground-truth keypoints), or from the frames before
(``crop="tracked"``, ``spacepose.inference.pose_sequences``: as predict and track crop), which is
also used when a split has neither poses nor boxes. Keypoints are decoded with the config's codec, mapped back to image px through the crop
affine and handed to PnP (``spacepose.pose``); metrics are in ``spacepose.metrics``.

The files written to the output folder are ``spacepose.reports.evaluation.write_evaluation``'s.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from spacepose import metrics
from spacepose.config import Config
from spacepose.data.records import Dataset
from spacepose.inference import (
    check_keypoint_count,
    predict_split,
)
from spacepose.inference.options import inference_device, model_for_inference
from spacepose.reports.evaluation import write_evaluation

__all__ = ["evaluate_checkpoint", "evaluate_model"]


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
    device = device if isinstance(device, torch.device) else inference_device(device, cfg)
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
    overrides: list[str] | None = None,
) -> dict[str, Any]:
    """Load a checkpoint and a dataset, then ``evaluate_model``; returns the metrics.json content.

    ``overrides``: ``eval.*`` / ``infer.*`` / ``track.*`` settings over the checkpoint's;
    ``test_rotations`` overrides its ``eval.test_rotations`` (None: keep it).
    ``splits``: a folder of ``<split>.txt`` sequence lists regrouping the dataset's sequences (e.g.
    SPARK's real and synthetic ones, docs/datasets.md). points.json is read under the checkpoint
    config's ``data.mockup_scale``.
    """
    from spacepose.data import detect_format, load_dataset

    model, cfg, torch_device = model_for_inference(checkpoint, device, overrides, test_rotations)
    resolved_format = detect_format(Path(data)) if format == "auto" else format
    dataset = load_dataset(data, format=resolved_format, camera=camera, points=points, splits=splits,
                           mockup_scale=cfg.data.mockup_scale, images_of=[split])
    return evaluate_model(
        model, cfg, dataset, split, Path(out_dir), torch_device, batch_size, limit_frames, overlays, crop,
        distance_edges, info={"checkpoint": str(checkpoint), "format": resolved_format}, workers=workers, progress=progress,
    )


