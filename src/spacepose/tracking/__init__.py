"""Sequence-level pose, the parts of ``spacepose track`` (issue 18) built so far: the look-alike
attitudes of a keypoint set (``lookalikes``) and an error-state EKF on SE(3) (``filter``)."""

from spacepose.tracking.filter import FilterState, initial_state, mahalanobis, predict, update
from spacepose.tracking.lookalikes import Lookalike, find_lookalikes, lookalike_pose, lookalikes_from_config

__all__ = ["FilterState", "Lookalike", "find_lookalikes", "initial_state", "lookalike_pose", "lookalikes_from_config",
           "mahalanobis", "predict", "update"]
