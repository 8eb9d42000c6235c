"""Inference: a dataset split or an image sequence -> ``Predictions`` (keypoints and PnP poses).

The one path from frames to poses that ``spacepose evaluate``, training validation and
``spacepose predict`` share::

    crop source          annotated boxes (annotated.py) | frames in time order (sequence.py): the
                         boxes file, the pose track (track.py), the whole-image search (search.py)
      -> network views   the crops, turned by eval.test_rotations, heatmaps averaged (views.py)
      -> decoding        argmax or DARK (spacepose.heatmaps), crop px -> image px
      -> PnP             spacepose.pose with the dataset's camera and 3D keypoints
      -> Predictions     predictions.py

Modules: ``options`` (device, autocast, threads, the inference config, checks), ``views``,
``crops`` (box geometry and the crop sources), ``search``, ``annotated`` (a DataLoader in batches),
``sequence`` (frames in time order: ``pose_sequences``, the one road of predict, track and
``evaluate --crop tracked``), ``track`` (the tracking crop source, ``track_split``), ``split``
(``predict_split``, which picks annotated or sequence inference), ``predictions``. Data flows one way: commands -> inference -> models /
pose / tracking / data; nothing here imports a command.
"""

from spacepose.inference.annotated import annotated_loader, predict_annotated
from spacepose.inference.crops import (
    BoxesFileCrops,
    CropChoice,
    CropSource,
    PreviousPoseCrops,
    crop_box,
    detection_box,
    keypoint_box,
    pose_box,
)
from spacepose.inference.options import (
    autocast,
    check_keypoint_count,
    inference_config,
    resolve_device,
    window_description,
    with_test_rotations,
)
from spacepose.inference.predictions import (
    Predictions,
    box_diagonals,
    concatenate_predictions,
)
from spacepose.inference.split import CROP_MODES, can_crop_from_labels, predict_split
from spacepose.inference.sequence import SequenceRun, default_crop_source, pose_sequences
from spacepose.inference.views import (
    infer_keypoints,
    quarter_turns,
    rotate_flow,
    turn_averaged_heatmaps,
)

__all__ = [
    "CROP_MODES",
    "BoxesFileCrops",
    "CropChoice",
    "CropSource",
    "PreviousPoseCrops",
    "SequenceRun",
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
    "pose_sequences",
    "default_crop_source",
    "quarter_turns",
    "resolve_device",
    "rotate_flow",
    "turn_averaged_heatmaps",
    "window_description",
    "with_test_rotations",
]
