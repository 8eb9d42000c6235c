"""Validation during training: the metrics that rank checkpoints, on one process or sharded."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from torch.utils.data import DataLoader

from spacepose import metrics
from spacepose.config import Config
from spacepose.data.records import Dataset
from spacepose.inference import (
    Predictions,
    concatenate_predictions,
    predict_annotated,
    with_test_rotations,
)
from spacepose.tracking.tracker import frame_confidence
from spacepose.train.distributed import DistributedContext

POSE_KEYS = ("pose_failures", "failure_rate", "posed_frames", "e_t", "e_t_median", "e_t_rel", "e_q_deg",
             "e_q_deg_median", "e_q_rad", "e_pose", "speed_score", "speed_score_thresholded")


def validation_metrics(predictions: Predictions) -> dict[str, float]:
    """Validation metrics of ``predictions`` over its labelled frames, for training logs.

    ``metrics.summarize`` keys, plus ``pck1``, ``pck5``, ``pck10``: the ground-truth-box PCK (stable
    for choosing checkpoints: a predicted box can grow with bad predictions), and
    ``confidence_median``: the median over the labelled frames of the keypoints' mean confidence,
    the scale of this model's heatmap peaks (``track.confidence_scale`` "validation" states the
    tracker's sure threshold against it). Without solved poses the pose keys are left out.
    """
    fm = predictions.frame_metrics()
    labelled_mask = fm.has_pose | fm.visible.any(axis=1)
    labelled = fm.subset(labelled_mask)
    out = metrics.summarize(labelled)
    for k in labelled.thresholds:
        out[f"pck{metrics.threshold_key(k)}"] = out[f"pck{metrics.threshold_key(k)}_gt"]
    per_frame = frame_confidence(predictions.confidence)
    out["confidence_median"] = float(np.median(per_frame[labelled_mask])) if labelled_mask.any() else float("nan")
    if predictions.poses is None:
        out = {k: v for k, v in out.items() if k not in POSE_KEYS}
    return {k: float(v) for k, v in out.items()}


@torch.inference_mode()
def validate(model: torch.nn.Module, loader: DataLoader, cfg: Config, dataset: Dataset, split: str,
             device: torch.device, poses: bool = True, distributed: bool = False) -> dict[str, float]:
    """PCK@1/5/10 (ground-truth box normalisation) and, when ``poses``, E_t, E_q and E_P on a split.

    One view per crop whatever ``eval.test_rotations`` says: validation only ranks checkpoints, and
    averaging turns would multiply its cost (``spacepose evaluate`` reports the averaged figures).
    ``distributed``: ``loader`` holds this rank's shard (``validation_shard``); every rank predicts
    its shard, the predictions are gathered, and every rank computes the same metrics over the
    whole split, so no rank waits in a collective while another validates.
    """
    was_training = model.training
    model.eval()
    if distributed:
        # BatchNorm statistics are updated by each rank's own last forward pass: validate the model
        # rank 0 saves, on every rank.
        for buffer in model.buffers():
            dist.broadcast(buffer, src=0)
    cfg = with_test_rotations(cfg, 1)
    result = predict_annotated(model, loader, cfg, dataset, split, device, solve_poses=poses, progress=False)
    model.train(was_training)
    if distributed:
        shards: list[Any] = [None] * dist.get_world_size()
        dist.all_gather_object(shards, result)
        result = concatenate_predictions(shards)
    return validation_metrics(result)


def validation_shard(samples: torch.utils.data.Dataset, ctx: DistributedContext) -> torch.utils.data.Dataset:
    """This rank's part of the validation samples: every world_size-th one from its rank (no padding,
    so the gathered shards are the split exactly once)."""
    if not ctx.enabled:
        return samples
    return torch.utils.data.Subset(samples, list(range(ctx.rank, len(samples), ctx.world_size)))


def metric_improves(name: str, value: float, best: float | None) -> bool:
    if best is None:
        return math.isfinite(value)
    lower_is_better = name.startswith("e_") or "err" in name or name.startswith("speed")
    return value < best if lower_is_better else value > best
