"""Sequence-level pose for ``spacepose track``: the look-alike attitudes of a keypoint set
(``lookalikes``), an error-state EKF on SE(3) with RTS smoothing (``filter``), a PnP pose's
covariance (``measurement``) and the multi-hypothesis sequence tracker (``tracker``)."""

from spacepose.tracking.filter import (
           FilterState,
           initial_state,
           mahalanobis,
           predict,
           update,
)
from spacepose.tracking.lookalikes import (
           Lookalike,
           find_lookalikes,
           lookalike_pose,
           lookalikes_from_config,
)
from spacepose.tracking.tracker import SequenceTracker, TrackedPose

__all__ = ["FilterState", "Lookalike", "SequenceTracker", "TrackedPose", "find_lookalikes", "initial_state",
           "lookalike_pose", "lookalikes_from_config", "mahalanobis", "predict", "update"]
