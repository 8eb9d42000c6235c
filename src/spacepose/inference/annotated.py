"""Inference with crops from the labels (the annotated box, else the box of the labelled
keypoints), as the paper assumes: a DataLoader of ``TripletDataset`` samples, in batches."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from spacepose.config import Config
from spacepose.data.records import Dataset
from spacepose.data.samples import TripletDataset
from spacepose.heatmaps import build_codecs
from spacepose.inference.crops import batch_to_image, crop_box
from spacepose.inference.options import needs_oracle_flow
from spacepose.inference.predictions import Predictions, box_diagonals, frame_fields
from spacepose.inference.views import infer_keypoints
from spacepose.pose import PoseBatch, solve_poses, stack_estimates
from spacepose.progress import progress_bar
from spacepose.resources import capped_workers


def limited_indices(total: int, limit: int | None) -> np.ndarray:
    """Evenly spaced sample indices, so a limited run still spans every sequence."""
    if limit is None or limit >= total:
        return np.arange(total)
    if limit < 1:
        raise ValueError(f"--limit-frames must be >= 1, got {limit}")
    return np.unique(np.linspace(0, total - 1, limit).round().astype(np.int64))


def annotated_loader(
    cfg: Config, dataset: Dataset, split: str, device: torch.device, with_flow: bool,
    batch_size: int | None = None, limit_frames: int | None = None, workers: int | None = None,
) -> torch.utils.data.DataLoader:
    """Batches of a split's triplets (``cfg`` from ``inference_config``: every frame a target), in
    order; about ``limit_frames`` evenly spaced ones when given. ``with_flow``: ground-truth flow."""
    samples = TripletDataset(dataset, split, cfg, train=False, with_flow=with_flow)
    subset = torch.utils.data.Subset(samples, limited_indices(len(samples), limit_frames).tolist())
    return torch.utils.data.DataLoader(
        subset,
        batch_size=batch_size or cfg.eval.batch_size,
        shuffle=False,
        num_workers=capped_workers(cfg.data.workers if workers is None else workers),
        pin_memory=device.type == "cuda",
        persistent_workers=False,
    )


_PARTS = ("kp", "conf", "gt", "vis", "q", "t", "seq", "frame", "box")


def _collect_batch(parts: dict[str, list[np.ndarray]], batch: dict[str, Any], keypoints: np.ndarray,
                   confidence: np.ndarray, cfg: Config) -> None:
    """Append one batch's predictions (crop px -> image px) and labels to ``parts``."""
    affines = batch["affine"].numpy()
    parts["kp"].append(batch_to_image(keypoints, affines))
    parts["conf"].append(confidence)
    parts["gt"].append(batch_to_image(batch["keypoints"].numpy().astype(np.float64), affines))
    parts["vis"].append(batch["visibility"].numpy())
    parts["q"].append(batch["q"].numpy())
    parts["t"].append(batch["t"].numpy())
    parts["seq"].append(batch["sequence_index"].numpy())
    parts["frame"].append(batch["frame_index"].numpy())
    parts["box"].append(np.stack([crop_box(a, cfg.data.input_size) for a in affines]))


def solve_all(keypoints: np.ndarray, confidence: np.ndarray, boxes: np.ndarray, dataset: Dataset, split: str,
              sequence_index: np.ndarray, cfg: Config) -> PoseBatch:
    """PnP for every frame (``spacepose.pose``) with the dataset's camera and each frame's
    sequence's 3D keypoints (``Dataset.points_of``)."""
    if len(keypoints) == 0:
        return stack_estimates([], dataset.num_keypoints)
    points = dataset.keypoints_3d
    if not dataset.one_spacecraft:
        sequences = dataset.split(split)
        points = np.stack([dataset.points_of(sequences[i]) for i in sequence_index])
    return solve_poses(keypoints, confidence, points, dataset.camera, cfg.eval, crop_diagonals=box_diagonals(boxes))


def predict_annotated(
    model: torch.nn.Module,
    loader: torch.utils.data.DataLoader,
    cfg: Config,
    dataset: Dataset,
    split: str,
    device: torch.device | str,
    solve_poses: bool = True,
    progress: bool = True,
    flow_of: Callable[[dict[str, Any]], torch.Tensor] | None = None,
) -> Predictions:
    """Run the model over a DataLoader of ``TripletDataset`` samples and solve PnP per frame.

    The loader may cover any subset of the split (``sequence_index`` / ``frame_index`` identify the
    frames). PnP uses ``dataset.camera`` and each sequence's 3D keypoints with ``cfg.eval``.
    ``flow_of``: the flow a motion-aware model is handed for a batch, float (B, K, 2, H, W) crop px
    (e.g. another estimate, to measure what the model reads from it); None: the batch's
    ground-truth flow for an oracle model, else the model's own estimator.
    """
    device = torch.device(device)
    codec, _ = build_codecs(cfg)
    model.eval()
    oracle = needs_oracle_flow(model, cfg)
    parts: dict[str, list[np.ndarray]] = {k: [] for k in _PARTS}
    for batch in progress_bar(loader, desc=f"evaluate {split}", unit="batch", enabled=progress):
        flow = flow_of(batch) if flow_of is not None else batch["flow"] if oracle else None
        if oracle and flow is None:
            raise ValueError("model.flow.model = oracle needs a loader with with_flow=True")
        keypoints, confidence = infer_keypoints(model, batch["images"], cfg, codec, device, flow)
        _collect_batch(parts, batch, keypoints, confidence, cfg)
    n = dataset.num_keypoints
    stacked = {k: np.concatenate(v) if v else np.zeros((0,)) for k, v in parts.items()}
    keypoints = stacked["kp"].reshape(-1, n, 2)
    confidence = stacked["conf"].reshape(-1, n)
    boxes = stacked["box"].reshape(-1, 4)
    sequence_index = stacked["seq"].astype(np.int64)
    frame_index = stacked["frame"].astype(np.int64)
    return Predictions(
        **frame_fields(dataset, split, sequence_index, frame_index),
        sequence_index=sequence_index,
        frame_index=frame_index,
        keypoints=keypoints,
        confidence=confidence,
        gt_keypoints=stacked["gt"].reshape(-1, n, 2),
        visibility=stacked["vis"].reshape(-1, n).astype(bool),
        q_gt=stacked["q"].reshape(-1, 4),
        t_gt=stacked["t"].reshape(-1, 3),
        poses=solve_all(keypoints, confidence, boxes, dataset, split, sequence_index, cfg) if solve_poses else None,
        boxes=boxes,
    )
