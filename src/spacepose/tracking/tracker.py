"""Tracking one sequence: per-frame PnP poses and their look-alikes into a filtered trajectory.

Each frame brings candidates: the PnP pose and, for each look-alike rotation, the pose that swaps
look-alike keypoints (``lookalikes.lookalike_pose``), all with the PnP pose's covariance, each with
the fit of its reprojected keypoints to the network's (``candidate_fits``). A track (one ``filter``
state) takes, among the candidates inside its gate (squared Mahalanobis distance d2 <= the gate),
the one of least d2 + fit, and otherwise coasts on its prediction; its cost sums d2 + fit, or the
gate plus the worst fit for a frame it could not use. The look-alike candidates of a frame form one
orbit, so every hypothesis finds a candidate: over time the right one pays the fit only where the
network answered with a look-alike, the others wherever it did not. With no track yet (the first
frame with a pose, or after a re-initialisation), one track opens per candidate: the hypotheses
stay open until their costs part by ``prune_margin``. The best track (lowest cost) gives each
frame's online estimate; when it has rejected ``reinit_after`` sure frames in a row (keypoints'
mean confidence >= ``sure_confidence``; ``reinit_after_unsure`` for a track no sure frame ever
supported), or gone ``max_coast`` frames in a row without a usable measurement, the tracks close
and new ones open at the next pose: a run of unsure frames that disagree is coasted through, not
believed. ``smoothed`` runs an RTS pass over each segment's winning track; a segment whose winner
never took a sure frame (a network fooled from a sequence's start, say) gives way, within
``max_coast`` frames, to the motion of its sure neighbours carried into it (``_bridge_unsure``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from spacepose.config import TrackConfig
from spacepose.data.records import Camera
from spacepose.geometry import project_points
from spacepose.pose import PoseEstimate
from spacepose.tracking import filter as ekf
from spacepose.tracking.lookalikes import Lookalike, lookalike_pose
from spacepose.tracking.measurement import measurement_covariance


@dataclass(frozen=True)
class Candidate:
    """A pose a frame's keypoints support: q (4,) xyzw, t (3,) m, covariance (6, 6), its label
    ("pnp", or "lookalike k" for the k-th look-alike) and its fit cost (``candidate_fits``)."""

    q: np.ndarray
    t: np.ndarray
    covariance: np.ndarray
    label: str
    fit: float = 0.0


@dataclass
class TrackedPose:
    """One frame's tracked estimate: q, t, angular velocity w (rad/s, camera axes), velocity v (m/s);
    whether the frame's measurement was used, which candidate (or ""), its d2, the tracks open, and
    whether a sure frame supports the estimate's track (``supported``: a pose to trust; False while
    only unsure frames have)."""

    q: np.ndarray
    t: np.ndarray
    w: np.ndarray
    v: np.ndarray
    used: bool
    candidate: str
    d2: float
    tracks_open: int
    supported: bool

    @classmethod
    def missing(cls) -> "TrackedPose":
        nan3 = np.full(3, np.nan)
        return cls(np.full(4, np.nan), nan3, nan3.copy(), nan3.copy(), False, "", float("nan"), 0, False)


@dataclass
class Track:
    """One hypothesis: its filter state, summed cost, frames in a row it could not use (sure ones,
    and all), and its history (filtered and predicted states, time steps, frame positions) for
    smoothing."""

    state: ekf.FilterState
    cost: float = 0.0
    unsupported: int = 0  # sure frames in a row it rejected
    sure_used: int = 0  # sure frames whose measurement it took
    coasted: int = 0  # frames in a row without a usable measurement, unsure ones included
    filtered: list[ekf.FilterState] = field(default_factory=list)
    predicted: list[ekf.FilterState | None] = field(default_factory=list)
    dts: list[float] = field(default_factory=list)
    positions: list[int] = field(default_factory=list)
    last: tuple[bool, str, float] = (True, "pnp", 0.0)
    against_network: int = 0  # frames in a row it took a look-alike over the network's own pose


def frame_confidence(confidence: np.ndarray) -> np.ndarray:
    """(F,) the keypoints' mean confidence of each frame from (F, N) heatmap peaks, NaN counted as 0:
    what ``track.sure_confidence`` is compared with, and a model's scale (its validation median)."""
    return np.nan_to_num(np.asarray(confidence, dtype=np.float64)).mean(axis=-1)


def sure_frames(confidence: np.ndarray, cfg: TrackConfig) -> np.ndarray:
    """(F,) bool: frames whose keypoints' mean confidence (F, N) reaches ``cfg.sure_confidence``
    (``frame_confidence``); only those re-initialise a track."""
    return frame_confidence(confidence) >= cfg.sure_confidence


def candidate_fits(q: np.ndarray, t: np.ndarray, keypoints: np.ndarray, confidence: np.ndarray,
                   keypoints_3d: np.ndarray, camera: Camera, sigma_px: float, cfg: TrackConfig) -> np.ndarray:
    """(C,) fit costs of C poses q (C, 4), t (C, 3): ``fit_weight`` x the confidence-weighted mean over
    keypoints of min((r / sigma)^2, clip^2), r the distance (image px) between a pose's projection of
    a keypoint and the network's keypoint (N, 2)."""
    finite = np.all(np.isfinite(keypoints), axis=1)
    weights = np.clip(np.nan_to_num(confidence), 0.0, 1.0) * finite
    if weights.sum() <= 0:
        return np.zeros(len(q))
    projected = project_points(q, t, keypoints_3d, camera.K, camera.dist)  # (C, N, 2)
    residual = np.linalg.norm(np.where(finite[:, None], projected - np.nan_to_num(keypoints), 0.0), axis=-1)
    scaled = np.minimum((residual / sigma_px) ** 2, cfg.fit_clip**2)
    return cfg.fit_weight * (scaled * weights).sum(axis=-1) / weights.sum()


def candidates_of(estimate: PoseEstimate, keypoints: np.ndarray, confidence: np.ndarray, lookalikes: list[Lookalike],
                  keypoints_3d: np.ndarray, camera: Camera, cfg: TrackConfig) -> list[Candidate]:
    """The frame's PnP pose and its look-alikes, with their fits to the frame's keypoints (image px)
    and confidences (none when PnP failed)."""
    if not estimate.success:
        return []
    # A frame whose keypoints the network is unsure of (mean confidence c) counts as keypoint noise
    # 1 / c times larger: a lost crop's pose then weighs little against the track.
    doubt = 1.0 / max(float(np.nan_to_num(confidence).mean()), 0.1)
    sigma = max(cfg.min_keypoint_sigma_px, float(np.nan_to_num(estimate.reprojection_px))) * doubt
    covariance = measurement_covariance(estimate.q, estimate.t, keypoints_3d, estimate.inliers, camera, sigma, 0.0)
    poses = [(estimate.q, estimate.t, "pnp")]
    poses += [(*lookalike_pose(estimate.q, estimate.t, lookalike, keypoints_3d), f"lookalike {k}")
              for k, lookalike in enumerate(lookalikes)]
    fits = candidate_fits(np.array([p[0] for p in poses]), np.array([p[1] for p in poses]), keypoints, confidence,
                          keypoints_3d, camera, sigma, cfg)
    return [Candidate(q, t, covariance, label, float(fit)) for (q, t, label), fit in zip(poses, fits)]


class SequenceTracker:
    """Online tracking of one sequence's frames, given in time order (module docstring)."""

    def __init__(self, lookalikes: list[Lookalike], keypoints_3d: np.ndarray, camera: Camera, cfg: TrackConfig):
        self.lookalikes, self.keypoints_3d, self.camera, self.cfg = lookalikes, keypoints_3d, camera, cfg
        self.tracks: list[Track] = []
        self.opened: list[Track] = []  # every track of the current segment, closed ones included
        self.closed: list[tuple[list[Track], list[Track]]] = []  # (open at its end, all) per finished segment
        self.time: float | None = None
        self.position = -1
        self.best_at: list[tuple[Track, int] | None] = []  # per frame: the best track and its history length
        self.times: list[float] = []  # per frame position, seconds

    def predicted_pose(self, time: float) -> tuple[np.ndarray, np.ndarray] | None:
        """The best track's pose predicted at ``time`` (for the next frame's crop), or None."""
        if not self.tracks:
            return None
        best = min(self.tracks, key=lambda track: track.cost)
        state = self._predict(best.state, time - self.time)
        return state.q, state.t

    def step(self, time: float, estimate: PoseEstimate, keypoints: np.ndarray, confidence: np.ndarray) -> TrackedPose:
        """Take the next frame (``time`` in seconds, after the previous frame's): its PnP result and
        the network's keypoints (N, 2) image px and confidences (N,) that gave it."""
        if self.time is not None and time <= self.time:
            raise ValueError(f"frames out of order: time {time} s after {self.time} s")
        dt = 0.0 if self.time is None else time - self.time
        self.time, self.position = time, self.position + 1
        self.times.append(time)
        found = candidates_of(estimate, keypoints, confidence, self.lookalikes, self.keypoints_3d, self.camera, self.cfg)
        sure = bool(sure_frames(np.asarray(confidence)[None], self.cfg)[0])
        if self.tracks:
            for track in self.tracks:
                self._advance(track, dt, found, sure)
            self._prune()
            best = min(self.tracks, key=lambda track: track.cost)
            # A track no sure frame ever supported yields sooner to sure frames that disagree.
            patience = self.cfg.reinit_after if best.sure_used else self.cfg.reinit_after_unsure
            if best.unsupported >= patience or best.coasted >= self.cfg.max_coast:
                self.closed.append((self.tracks, self.opened))
                self.tracks, self.opened = [], []
            elif best.against_network >= self.cfg.reopen_after and found:
                self._reopen(best, found, sure)
        if not self.tracks and found:
            self.tracks = [self._open(candidate, sure) for candidate in found]
            self.opened = list(self.tracks)
        if not self.tracks:
            self.best_at.append(None)
            return TrackedPose.missing()
        best = min(self.tracks, key=lambda track: track.cost)
        self.best_at.append((best, len(best.filtered)))
        used, label, d2 = best.last
        return TrackedPose(best.state.q, best.state.t, best.state.w, best.state.v, used, label, d2, len(self.tracks),
                           best.sure_used > 0)

    def _predict(self, state: ekf.FilterState, dt: float) -> ekf.FilterState:
        return ekf.predict(state, dt, np.radians(self.cfg.angular_accel_deg) ** 2, self.cfg.linear_accel_m**2)

    def _open(self, candidate: Candidate, sure: bool) -> Track:
        state = ekf.initial_state(candidate.q, candidate.t, candidate.covariance,
                                  np.radians(self.cfg.initial_rate_deg_s), self.cfg.initial_speed_m_s)
        return Track(state, cost=candidate.fit, sure_used=int(sure), filtered=[state], predicted=[None],
                     dts=[0.0], positions=[self.position], last=(True, candidate.label, 0.0))

    def _advance(self, track: Track, dt: float, found: list[Candidate], sure: bool) -> None:
        """Predict ``track`` into this frame and update it with its cheapest gated candidate;
        ``sure``: whether the frame's rejection counts toward re-initialisation."""
        predicted = self._predict(track.state, dt)
        distances = list(ekf.mahalanobis_many(predicted, np.array([c.q for c in found]), np.array([c.t for c in found]),
                                              found[0].covariance)) if found else []
        gated = [i for i, d2 in enumerate(distances) if d2 <= self.cfg.gate_chi2]
        if gated:
            chosen = min(gated, key=lambda i: distances[i] + found[i].fit)
            candidate = found[chosen]
            track.state = ekf.update(predicted, candidate.q, candidate.t, candidate.covariance)
            track.cost += distances[chosen] + candidate.fit
            track.unsupported = track.coasted = 0
            track.sure_used += int(sure)
            track.against_network = 0 if candidate.label == "pnp" else track.against_network + 1
            track.last = (True, candidate.label, distances[chosen])
        else:
            track.state = predicted
            track.cost += (self.cfg.gate_chi2 + max(c.fit for c in found)) if found else 0.0
            track.unsupported = track.unsupported + 1 if sure else track.unsupported
            track.coasted += 1
            track.last = (False, "", min(distances) if distances else float("nan"))
        track.filtered.append(track.state)
        track.predicted.append(predicted)
        track.dts.append(dt)
        track.positions.append(self.position)

    def _reopen(self, best: Track, found: list[Candidate], sure: bool) -> None:
        """Open the frame's candidates as hypotheses beside ``best``, at its cost; their history
        starts here, so smoothing uses a reopened track's frames only (``smoothed``)."""
        for candidate in found:
            track = self._open(candidate, sure)
            track.cost += best.cost
            self.tracks.append(track)
            self.opened.append(track)
        best.against_network = 0

    def _prune(self) -> None:
        best = min(track.cost for track in self.tracks)
        self.tracks = [track for track in self.tracks if track.cost <= best + self.cfg.prune_margin]

    def lagged(self, frames: int, lag: int) -> list[ekf.FilterState | None]:
        """Per frame position t, the fixed-lag smoothed state: RTS over frames t..t + lag of the
        track that was best at frame t + lag (or at the last frame), using no later frame; lag 0 is
        the online filter's own estimate. A pose of frame t from a window model is known only at
        t + its look-ahead, so smoothing over that lag costs no further latency."""
        out: list[ekf.FilterState | None] = [None] * frames
        for t in range(frames):
            record = self.best_at[min(t + lag, len(self.best_at) - 1)] if self.best_at else None
            if record is None:
                continue
            track, length = record
            start = t - track.positions[0]  # a track has one entry per frame from its first
            if not 0 <= start < length:
                continue
            if start == length - 1:
                out[t] = track.filtered[start]
                continue
            states = ekf.smooth(track.filtered[start:length], [None] + track.predicted[start + 1:length],
                                track.dts[start:length])
            out[t] = states[0]
        return out

    def smoothed(self, frames: int) -> list[ekf.FilterState | None]:
        """Per frame position (0..frames-1), the RTS-smoothed state (``smoothed_with_support``)."""
        return self.smoothed_with_support(frames)[0]

    def smoothed_with_support(self, frames: int) -> tuple[list[ekf.FilterState | None], np.ndarray]:
        """Per frame position (0..frames-1), the RTS-smoothed state of the track that explains it
        best: its segment's winner (the cheapest track open at the segment's end), and, for frames
        before a reopened winner began, the tracks that lived longest (None where no track covered
        the frame); frames of tracks that never took a sure frame bridged from their sure
        neighbours (``_bridge_unsure``). Also (frames,) bool: whether a sure frame supports each
        frame's state (its track's, or the neighbour's it was bridged from). Call after the
        sequence's last frame."""
        out: list[ekf.FilterState | None] = [None] * frames
        sure = np.zeros(frames, bool)  # whether the frame's state comes from a track with sure support
        segments = self.closed + ([(self.tracks, self.opened)] if self.tracks else [])
        for alive, opened in segments:
            winner = min(alive, key=lambda track: track.cost)
            others = sorted((t for t in opened if t is not winner), key=lambda t: t.positions[-1], reverse=True)
            for track in [winner] + others:
                states = None
                for position, index in zip(track.positions, range(len(track.positions))):
                    if out[position] is None:
                        states = states or ekf.smooth(track.filtered, track.predicted, track.dts)
                        out[position], sure[position] = states[index], track.sure_used > 0
        return self._bridge_unsure(out, sure)

    def _bridge_unsure(self, out: list[ekf.FilterState | None],
                       sure: np.ndarray) -> tuple[list[ekf.FilterState | None], np.ndarray]:
        """Each run of frames whose states no sure frame supports, next to frames that are: each
        frame takes the nearer sure neighbour's state carried to its time at constant rates
        (``filter.extrapolate``), if that neighbour is at most ``max_coast`` frames away. Returns
        the states and which frames a sure frame now supports."""
        anchors = np.flatnonzero(sure)
        bridged, supported = list(out), sure.copy()
        if len(anchors) == 0:
            return bridged, supported
        for position in np.flatnonzero(~sure & np.array([state is not None for state in out])):
            nearest = int(anchors[np.argmin(np.abs(anchors - position))])
            if abs(nearest - position) <= self.cfg.max_coast:
                bridged[position] = ekf.extrapolate(out[nearest], self.times[position] - self.times[nearest])
                supported[position] = True
        return bridged, supported
