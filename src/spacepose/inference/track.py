"""Tracking: the crop source that tracks (``TrackCrops``), and ``track_split``, which poses a
split's frames through ``inference.sequence.pose_sequences`` with it and filters them into tracks
(``spacepose.tracking``).

Before a frame is read, its crop is the box of the last frame's keypoints moved as the best track's
prediction at the frame's time (attitude, position and their rates) moves the projected keypoints;
with no track (the first frame, a lost track, or after a frame whose keypoints' mean confidence is
below ``track.redetect_confidence``) there is no crop and the frame is searched for. After the
frame's PnP, the frame's pose, keypoints and confidences go to the sequence's ``SequenceTracker``.
Online: the tracked pose of frame t uses no frame after t + the model's look-ahead
(``online_lag``): the network has to wait for those frames before it can pose frame t, so the
track is smoothed over them at no further latency (a fixed-lag smoother,
``SequenceTracker.lagged``); a causal window or the single-frame model tracks causally.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch

from spacepose.config import Config
from spacepose.data.records import Dataset, Frame
from spacepose.inference.crops import (
    BoxesFileCrops,
    CropChoice,
    PreviousPoseCrops,
    at_least,
    keypoint_box,
    min_box_side,
    plausible_box,
    pose_box,
)
from spacepose.inference.predictions import Predictions
from spacepose.inference.sequence import pose_sequences
from spacepose.pose import PoseEstimate
from spacepose.tracking.lookalikes import Lookalike, find_lookalikes, lookalikes_from_config
from spacepose.tracking.tracker import SequenceTracker, TrackedPose


def track_lookalikes(cfg: Config, keypoints_3d: np.ndarray) -> list[Lookalike]:
    """The look-alikes the tracker tries: the configured rotations (``track.lookalikes``) and those
    ``find_lookalikes`` finds within ``track.lookalike_tolerance`` that are not among them."""
    configured = lookalikes_from_config([list(r) for r in cfg.track.lookalikes], keypoints_3d)
    found = find_lookalikes(keypoints_3d, tolerance=cfg.track.lookalike_tolerance)

    def same(a: Lookalike, b: Lookalike) -> bool:
        return np.degrees(np.arccos(np.clip((np.trace(a.rotation.T @ b.rotation) - 1) / 2, -1, 1))) < 2.0

    return configured + [f for f in found if not any(same(f, c) for c in configured)]


class TrackCrops:
    """The crop source that tracks (``inference.crops.CropSource``): one ``SequenceTracker`` per
    sequence; ``update`` returns the frame's online ``TrackedPose``. ``filter_seconds``: the time
    spent in the trackers. With ``track.crop_from_track`` false the crops come from the previous
    frame's PnP pose instead (the tracks are made all the same)."""

    def __init__(self, dataset: Dataset, cfg: Config):
        self.lookalikes = track_lookalikes(cfg, dataset.keypoints_3d)
        self.own_points = dataset.own_points()  # a fleet's sequences have their own keypoints
        self.previous_pose = PreviousPoseCrops(dataset)
        self.dataset, self.cfg = dataset, cfg
        self.trackers: dict[int, SequenceTracker] = {}
        # Per sequence: the box of the last frame's keypoints (image px) and the box of the keypoints
        # projected with the pose it was seen at; the next crop moves the first as the predicted
        # pose moves the second.
        self.last_box: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self.filter_seconds = 0.0

    def points(self, frame: Frame) -> np.ndarray:
        """The 3D keypoints of ``frame``'s spacecraft."""
        return self.own_points.get(frame.sequence, self.dataset.keypoints_3d)

    def tracker(self, sequence_index: int, frame: Frame) -> SequenceTracker:
        if sequence_index not in self.trackers:
            points = self.points(frame)
            lookalikes = self.lookalikes if frame.sequence not in self.own_points else track_lookalikes(self.cfg, points)
            self.trackers[sequence_index] = SequenceTracker(lookalikes, points, self.dataset.camera, self.cfg.track)
        return self.trackers[sequence_index]

    def box(self, sequence_index: int, frame: Frame) -> CropChoice | None:
        """The last frame's keypoint box moved (and scaled) as the track's prediction moves the
        projected keypoints; None without a track or when that box is implausible.

        The keypoints' own box rather than the box of the predicted pose's projection: the
        network's 2D keypoints fix the spacecraft's extent in the image far better than PnP fixes
        its depth, and a crop of the wrong scale feeds back into worse keypoints."""
        if not self.cfg.track.crop_from_track:
            return self.previous_pose.box(sequence_index, frame)
        predicted = self.tracker(sequence_index, frame).predicted_pose(float(frame.timestamp))
        if predicted is None or sequence_index not in self.last_box:
            return None
        box, before = self.last_box[sequence_index]
        after = pose_box(*predicted, self.points(frame), self.dataset.camera)
        moved = at_least(_moved_box(box, before, after), min_box_side(self.cfg.data.input_size))
        return CropChoice(moved, "track") if plausible_box(moved, self.dataset.camera) else None

    def update(self, sequence_index: int, frame: Frame, estimate: PoseEstimate, keypoints: np.ndarray,
               confidence: np.ndarray) -> TrackedPose:
        self.previous_pose.update(sequence_index, frame, estimate, keypoints, confidence)
        t0 = time.perf_counter()
        tracked = self.tracker(sequence_index, frame).step(float(frame.timestamp), estimate, keypoints, confidence)
        self.filter_seconds += time.perf_counter() - t0
        # Every keypoint (the spacecraft's whole extent), with headroom: a crop smaller than the
        # spacecraft pulls its keypoints inside it, which would shrink the next crop again.
        box = keypoint_box(keypoints, confidence, 0.0, self.cfg.track.track_box_enlarge)
        lost = float(np.nan_to_num(confidence).mean()) < self.cfg.track.redetect_confidence
        if lost or not np.all(np.isfinite(tracked.q)):
            self.last_box.pop(sequence_index, None)  # the next frame is searched for
        elif box is not None and tracked.used:
            seen = pose_box(tracked.q, tracked.t, self.points(frame), self.dataset.camera)
            self.last_box[sequence_index] = (box, seen)
        return tracked


def _moved_box(box: np.ndarray, before: np.ndarray, after: np.ndarray) -> np.ndarray:
    """``box`` shifted by the centre shift from ``before`` to ``after`` and scaled by their size ratio."""
    centre = (box[:2] + box[2:]) / 2 + ((after[:2] + after[2:]) - (before[:2] + before[2:])) / 2
    side_before = max(before[2] - before[0], before[3] - before[1], 1e-6)
    side_after = max(after[2] - after[0], after[3] - after[1], 1e-6)
    half = (box[2:] - box[:2]) / 2 * float(np.clip(side_after / side_before, 0.8, 1.25))
    return np.concatenate([centre - half, centre + half])


@dataclass
class TrackedPoses:
    """Per frame of a ``Predictions`` (same order): q (F, 4), t (F, 3), w (F, 3) rad/s and v (F, 3)
    m/s, NaN where no track covered the frame; used (F,) whether the frame's measurement was taken;
    candidate (F,) which one ("pnp", "lookalike k" or ""); supported (F,) whether a sure frame
    supports the estimate (``TrackedPose.supported``)."""

    q: np.ndarray
    t: np.ndarray
    w: np.ndarray
    v: np.ndarray
    used: np.ndarray
    candidate: np.ndarray
    supported: np.ndarray


def _stack(poses: list[TrackedPose | None]) -> TrackedPoses:
    poses = [p if p is not None else TrackedPose.missing() for p in poses]
    return TrackedPoses(*(np.array([getattr(p, name) for p in poses]) for name in ("q", "t", "w", "v")),
                        np.array([p.used for p in poses], dtype=bool), np.array([p.candidate for p in poses], dtype=object),
                        np.array([p.supported for p in poses], dtype=bool))


@dataclass
class TrackRun:
    """What ``track_split`` gives: the per-frame ``predictions``, the ``online`` track, the
    ``smoothed`` one (None unless asked for), the look-alikes tried, the trackers' seconds, the
    network passes run and which frames were searched for on the whole image."""

    predictions: Predictions
    online: TrackedPoses
    smoothed: TrackedPoses | None
    lookalikes: list[Lookalike]
    filter_seconds: float
    passes: int = 0
    searched: np.ndarray | None = None


def online_lag(cfg: Config) -> int:
    """Frames the online track may look past frame t: the model's look-ahead (a motion-aware model
    of the paper's window needs frame t + g before it can pose frame t; 0 for causal windows and
    the single-frame model)."""
    return cfg.data.look_ahead if cfg.model.motion_aware else 0


def track_split(model: torch.nn.Module, cfg: Config, dataset: Dataset, split: str, device: torch.device,
                smooth: bool = False, boxes: dict[tuple[str, str], np.ndarray] | None = None,
                progress: bool = True) -> TrackRun:
    """Track every sequence of a split (module docstring); ``smooth`` adds the offline RTS pass;
    ``boxes``: a boxes file's boxes ({(sequence, filename): box}), used where it has the frame."""
    crops = TrackCrops(dataset, cfg)
    run = pose_sequences(model, cfg, dataset, split, device, crops=BoxesFileCrops(boxes, crops) if boxes else crops,
                         progress=progress)
    predictions, online = run.predictions, list(run.annotations)
    lag = online_lag(cfg)
    if lag > 0:  # a window model's pose of frame t exists at t + lag: smooth over those frames
        online = _lagged(crops, predictions, online, lag)
    smoothed = _smoothed(crops, predictions) if smooth else None
    return TrackRun(predictions, _stack(online), smoothed, crops.lookalikes, crops.filter_seconds, run.passes,
                    run.searched)


def _frames_per_sequence(predictions: Predictions) -> dict[int, int]:
    return {int(s): int((predictions.sequence_index == s).sum()) for s in np.unique(predictions.sequence_index)}


def _lagged(crops: TrackCrops, predictions: Predictions, online: list[TrackedPose], lag: int) -> list[TrackedPose]:
    """The online poses smoothed over the model's look-ahead (``SequenceTracker.lagged``)."""
    t0 = time.perf_counter()
    counts = _frames_per_sequence(predictions)
    per_sequence = {s: tracker.lagged(counts[s], lag) for s, tracker in crops.trackers.items()}
    crops.filter_seconds += time.perf_counter() - t0
    lagged = list(online)
    for row, (s, f) in enumerate(zip(predictions.sequence_index, predictions.frame_index)):
        state = per_sequence[int(s)][int(f)]
        if state is not None:
            p = online[row]
            lagged[row] = TrackedPose(state.q, state.t, state.w, state.v, p.used, p.candidate, p.d2, p.tracks_open,
                                      p.supported)
    return lagged


def _smoothed(crops: TrackCrops, predictions: Predictions) -> TrackedPoses:
    """The offline forward-backward (RTS) pass over whole sequences."""
    t0 = time.perf_counter()
    counts = _frames_per_sequence(predictions)
    per_sequence = {s: tracker.smoothed_with_support(counts[s]) for s, tracker in crops.trackers.items()}
    crops.filter_seconds += time.perf_counter() - t0
    rows = [(per_sequence[int(s)][0][int(f)], bool(per_sequence[int(s)][1][int(f)]))
            for s, f in zip(predictions.sequence_index, predictions.frame_index)]
    return _stack([None if st is None else TrackedPose(st.q, st.t, st.w, st.v, True, "", 0.0, 1, supported)
                   for st, supported in rows])
