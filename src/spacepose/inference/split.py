"""``predict_split``: a dataset split -> ``Predictions``, with crops from the labels or tracked."""

from __future__ import annotations

import torch

from spacepose.config import Config, ConfigError
from spacepose.data.records import Dataset
from spacepose.inference.annotated import annotated_loader, predict_annotated
from spacepose.inference.options import inference_config, needs_oracle_flow
from spacepose.inference.predictions import Predictions
from spacepose.inference.sequence import first_frames, pose_sequences

CROP_MODES = ("annotated", "tracked")


def can_crop_from_labels(dataset: Dataset, split: str) -> bool:
    """Whether every frame of the split has a pose, a box or 2D keypoints to crop around."""
    return all(f.has_pose or f.bbox is not None or f.keypoints_2d is not None
               for s in dataset.split(split) for f in s.frames)


def predict_split(
    model: torch.nn.Module,
    cfg: Config,
    dataset: Dataset,
    split: str,
    device: torch.device,
    crop: str = "annotated",
    batch_size: int | None = None,
    limit_frames: int | None = None,
    workers: int | None = None,
    progress: bool = True,
) -> tuple[Predictions, str]:
    """Predictions for every frame of a split, and the crop mode actually used.

    crop "annotated": the paper's protocol, crops from the labels (``predict_annotated``);
    "tracked", or a split without labels to crop around: frames in time order, each cropped where
    the earlier frames place the spacecraft (``inference.sequence.pose_sequences``, the crop
    source of predict and track). ``limit_frames``: about that many frames, evenly spaced
    (annotated) or the first of each sequence (tracked, which needs consecutive frames).
    """
    if crop not in CROP_MODES:
        raise ConfigError(f"--crop {crop!r}: expected one of {', '.join(CROP_MODES)}")
    eval_cfg = inference_config(cfg)
    if crop == "tracked" or not can_crop_from_labels(dataset, split):
        subset = first_frames(dataset, split, limit_frames)
        return pose_sequences(model, eval_cfg, subset, split, device, progress=progress).predictions, "tracked"
    loader = annotated_loader(eval_cfg, dataset, split, device, needs_oracle_flow(model, cfg),
                              batch_size, limit_frames, workers)
    return predict_annotated(model, loader, eval_cfg, dataset, split, device, progress=progress), "annotated"
