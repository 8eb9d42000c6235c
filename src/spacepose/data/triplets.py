"""Triplet sampling: a target frame t and its neighbours t - g and t + g in one sequence.

Indices are positions in ``Sequence.frames`` (sorted by frame number), so g counts frames of the
sequence as stored; g = 7 in the paper ("a seven-frame interval").

Edge policy (``cfg.data.edge_policy``):

- "skip": only targets with both neighbours inside the sequence, g <= t <= n - 1 - g; a sequence
  shorter than 2g + 1 frames gives no target.
- "clamp": every frame is a target; a neighbour outside the sequence is clamped to its first or
  last frame (so it is nearer than g, or t itself at the ends; in a sequence of one frame all
  three are the same frame).

Target stride k (``cfg.data.target_stride``): every k-th of the eligible targets of each sequence,
starting with the first eligible one.

Single-frame mode (the N-MA baseline): both neighbours are the target itself, and the targets are
those the motion-aware sampler would choose under the same policy, so the two models are trained
and scored on the same frames.
"""

from __future__ import annotations

from dataclasses import dataclass

from spacepose.data.records import Sequence

EDGE_POLICIES = ("skip", "clamp")


@dataclass(frozen=True)
class Triplet:
    """Positions of one sample: ``sequence_index`` in the split's list of sequences, and the
    target, previous and next frames as indices into that sequence's ``frames``."""

    sequence_index: int
    target: int
    prev: int
    next: int

    @property
    def frames(self) -> tuple[int, int, int]:
        """(prev, target, next): the triplet order used everywhere (t-g, t, t+g)."""
        return (self.prev, self.target, self.next)


def sequence_triplets(
    sequence_index: int,
    length: int,
    gap: int,
    edge_policy: str = "clamp",
    target_stride: int = 1,
    single_frame: bool = False,
) -> list[Triplet]:
    """The triplets of one sequence of ``length`` frames (module docstring for the rules)."""
    if gap < 1:
        raise ValueError(f"gap must be >= 1, got {gap}")
    if target_stride < 1:
        raise ValueError(f"target_stride must be >= 1, got {target_stride}")
    if edge_policy not in EDGE_POLICIES:
        raise ValueError(f"edge_policy {edge_policy!r}; expected one of {', '.join(EDGE_POLICIES)}")
    if edge_policy == "skip":
        eligible = range(gap, length - gap)
    else:
        eligible = range(length)
    triplets = []
    for t in eligible[::target_stride]:
        if single_frame:
            prev, nxt = t, t
        else:
            prev, nxt = max(t - gap, 0), min(t + gap, length - 1)
        triplets.append(Triplet(sequence_index, t, prev, nxt))
    return triplets


def sample_triplets(
    sequences: list[Sequence],
    gap: int,
    edge_policy: str = "clamp",
    target_stride: int = 1,
    single_frame: bool = False,
) -> list[Triplet]:
    """All triplets of an epoch over ``sequences``, in sequence then frame order."""
    triplets: list[Triplet] = []
    for index, sequence in enumerate(sequences):
        triplets += sequence_triplets(index, len(sequence.frames), gap, edge_policy, target_stride, single_frame)
    return triplets
