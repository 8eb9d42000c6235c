"""Inference: a dataset split or an image sequence -> ``Predictions`` (keypoints and PnP poses).

The one path from frames to poses that ``spacepose evaluate``, training validation and
``spacepose predict`` share::

    crop source          annotated boxes (crops.py via the samples) | the pose tracker (tracked.py)
      -> network views   the crops, turned by eval.test_rotations, heatmaps averaged (views.py)
      -> decoding        argmax or DARK (spacepose.heatmaps), crop px -> image px
      -> PnP             spacepose.pose with the dataset's camera and 3D keypoints
      -> Predictions     predictions.py

Modules: ``options`` (device, autocast, the inference config, checks), ``views``, ``crops``,
``annotated`` (a DataLoader in batches), ``tracked`` (frames in time order), ``split``
(``predict_split``, which picks the crop source), ``predictions``. Data flows one way: commands ->
inference -> models / pose / data; nothing here imports a command.
"""

from spacepose.inference.annotated import annotated_loader, predict_annotated
from spacepose.inference.crops import CropTracker, crop_box, detection_box, keypoint_box, pose_box
from spacepose.inference.options import (
    autocast,
    check_keypoint_count,
    inference_config,
    resolve_device,
    window_description,
    with_test_rotations,
)
from spacepose.inference.predictions import Predictions, box_diagonals, concatenate_predictions
from spacepose.inference.split import CROP_MODES, can_crop_from_labels, predict_split
from spacepose.inference.tracked import predict_tracked
from spacepose.inference.views import infer_keypoints, quarter_turns, rotate_flow, turn_averaged_heatmaps

__all__ = [
    "CROP_MODES",
    "CropTracker",
    "Predictions",
    "annotated_loader",
    "autocast",
    "box_diagonals",
    "can_crop_from_labels",
    "check_keypoint_count",
    "concatenate_predictions",
    "crop_box",
    "detection_box",
    "infer_keypoints",
    "inference_config",
    "keypoint_box",
    "pose_box",
    "predict_annotated",
    "predict_split",
    "predict_tracked",
    "quarter_turns",
    "resolve_device",
    "rotate_flow",
    "turn_averaged_heatmaps",
    "window_description",
    "with_test_rotations",
]
