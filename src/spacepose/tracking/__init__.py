"""Sequence-level pose: the look-alike attitudes of a keypoint set (``lookalikes``), the first part
of ``spacepose track`` (issue 18)."""

from spacepose.tracking.lookalikes import Lookalike, find_lookalikes, lookalike_pose, lookalikes_from_config

__all__ = ["Lookalike", "find_lookalikes", "lookalike_pose", "lookalikes_from_config"]
