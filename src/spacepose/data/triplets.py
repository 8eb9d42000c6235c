"""Window sampling: a target frame t and its neighbours t + o for each offset o of the window.

The paper's window is offsets (-g, +g) with g = 7 ("a seven-frame interval"), the samples'
triplets t-g, t, t+g; ``data.offsets`` sets any other, e.g. causal (-14, -7) or long
(-14, -7, 7, 14). Indices are positions in ``Sequence.frames`` (sorted by frame number), so an
offset counts frames of the sequence as stored. A sample's frames are in time order, the target at
``target_slot`` (``DataConfig.window``); for the paper's window that is (t-g, t, t+g) with the
target in the middle.

Edge policy (``cfg.data.edge_policy``):

- "skip": only targets whose every neighbour lies inside the sequence; a sequence shorter than the
  window gives no target.
- "clamp": every frame is a target; a neighbour outside the sequence is clamped to its first or
  last frame (so it is nearer than its offset, or t itself at the ends; in a sequence of one frame
  every slot is the same frame). A causal window stays causal: a clamped past neighbour is never
  after t.

Target stride k (``cfg.data.target_stride``): every k-th of the eligible targets of each sequence,
starting with the first eligible one.

Single-frame mode (the N-MA baseline): every slot is the target itself, and the targets are those
the motion-aware sampler would choose under the same policy, so the two models are trained and
scored on the same frames.
"""

from __future__ import annotations

from dataclasses import dataclass

from spacepose.config import window_of
from spacepose.data.records import Sequence

EDGE_POLICIES = ("skip", "clamp")


@dataclass(frozen=True)
class Triplet:
    """Positions of one sample (a triplet for the paper's window): ``sequence_index`` in the split's
    list of sequences, the ``target`` frame, and ``frames``, every frame of the window as indices
    into that sequence's ``frames`` in time order, the target at ``target_slot``."""

    sequence_index: int
    target: int
    frames: tuple[int, ...]
    target_slot: int = 1

    @property
    def neighbours(self) -> tuple[int, ...]:
        """The neighbour frames, in window order (the target's slot left out)."""
        return self.frames[: self.target_slot] + self.frames[self.target_slot + 1 :]


def _check(edge_policy: str, target_stride: int) -> None:
    if target_stride < 1:
        raise ValueError(f"target_stride must be >= 1, got {target_stride}")
    if edge_policy not in EDGE_POLICIES:
        raise ValueError(f"edge_policy {edge_policy!r}; expected one of {', '.join(EDGE_POLICIES)}")


def sequence_triplets(
    sequence_index: int,
    length: int,
    offsets: tuple[int, ...],
    edge_policy: str = "clamp",
    target_stride: int = 1,
    single_frame: bool = False,
) -> list[Triplet]:
    """The samples of one sequence of ``length`` frames (module docstring for the rules)."""
    _check(edge_policy, target_stride)
    window = window_of(offsets)  # ValueError for offsets that are not non-zero and increasing
    slot = window.index(0)
    if edge_policy == "skip":
        eligible = range(max(0, -window[0]), length - max(0, window[-1]))
    else:
        eligible = range(length)
    triplets = []
    for t in eligible[::target_stride]:
        if single_frame:
            frames = (t,) * len(window)
        else:
            frames = tuple(min(max(t + o, 0), length - 1) for o in window)
        triplets.append(Triplet(sequence_index, t, frames, slot))
    return triplets


def sample_triplets(
    sequences: list[Sequence],
    offsets: tuple[int, ...],
    edge_policy: str = "clamp",
    target_stride: int = 1,
    single_frame: bool = False,
) -> list[Triplet]:
    """All samples of an epoch over ``sequences``, in sequence then frame order."""
    triplets: list[Triplet] = []
    for index, sequence in enumerate(sequences):
        triplets += sequence_triplets(index, len(sequence.frames), offsets, edge_policy, target_stride, single_frame)
    return triplets
