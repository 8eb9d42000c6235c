"""The SE(3) filter: a constant-rate tumble is tracked with bounded error; a half-turned
measurement lies far outside the gate."""

from __future__ import annotations

import numpy as np
import pytest

from spacepose.geometry import quat_from_axis_angle, quat_multiply
from spacepose.metrics import rotation_error
from spacepose.tracking.filter import (
    CHI2_6DOF_999,
    initial_state,
    mahalanobis,
    predict,
    update,
)

DT = 0.1
RATE = np.radians(10.0) * np.array([0.3, 0.9, -0.3]) / np.linalg.norm([0.3, 0.9, -0.3])  # 10 deg/s
MEASUREMENT_COV = np.diag([np.radians(2.0) ** 2] * 3 + [0.05**2] * 3)


def truth(k: int) -> tuple[np.ndarray, np.ndarray]:
    q0 = quat_from_axis_angle(np.array([1.0, 0.2, 0.1]), 0.4)
    angle = np.linalg.norm(RATE) * DT * k
    q = quat_multiply(quat_from_axis_angle(RATE / np.linalg.norm(RATE), angle), q0)
    return q, np.array([0.2, -0.1, 10.0]) + np.array([0.0, 0.01, -0.05]) * k


def test_a_constant_rate_tumble_is_tracked_with_bounded_error() -> None:
    rng = np.random.default_rng(0)
    sigma_q, sigma_t = np.radians(2.0), 0.05
    state = None
    errors = []
    for k in range(150):
        q, t = truth(k)
        noisy_q = quat_multiply(quat_from_axis_angle(rng.normal(size=3), sigma_q * abs(rng.normal())), q)
        noisy_t = t + sigma_t * rng.normal(size=3)
        if state is None:
            state = initial_state(noisy_q, noisy_t, MEASUREMENT_COV, np.radians(30.0), 1.0)
            continue
        state = predict(state, DT, np.radians(1.0) ** 2, 0.01**2)
        assert mahalanobis(state, noisy_q, noisy_t, MEASUREMENT_COV) < CHI2_6DOF_999
        state = update(state, noisy_q, noisy_t, MEASUREMENT_COV)
        errors.append((np.degrees(rotation_error(state.q[None], q[None])[0]), np.linalg.norm(state.t - t)))
    settled = np.array(errors[30:])
    assert settled[:, 0].max() < 2.0 and settled[:, 0].mean() < 0.8  # below the 2 deg measurement noise
    assert settled[:, 1].mean() < 0.03
    np.testing.assert_allclose(state.w, RATE, atol=np.radians(1.0))
    np.testing.assert_allclose(state.v, [0.0, 0.1, -0.5], atol=0.05)


def test_a_half_turned_measurement_is_outside_the_gate() -> None:
    state = initial_state(*truth(0), MEASUREMENT_COV, np.radians(30.0), 1.0)
    for k in range(1, 20):
        state = update(predict(state, DT, np.radians(1.0) ** 2, 0.01**2), *truth(k), MEASUREMENT_COV)
    q, t = truth(20)
    state = predict(state, DT, np.radians(1.0) ** 2, 0.01**2)
    flipped = quat_multiply(q, quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), np.pi))  # a body half turn
    assert mahalanobis(state, q, t, MEASUREMENT_COV) < CHI2_6DOF_999
    assert mahalanobis(state, flipped, t, MEASUREMENT_COV) > 100 * CHI2_6DOF_999


PROBA2_LIKE = np.array([[0.015, 1.08, 0.375], [0.015, 1.08, -0.375], [0.015, -1.08, 0.375], [0.015, -1.08, -0.375],
                        [0.3, 0.35, -0.4], [-0.3, -0.35, -0.4], [0.12, -0.15, 0.68], [0.15, 0.2, -0.55]])


def test_the_tracker_resolves_half_turned_stretches_and_smooths() -> None:
    """A tumble whose network answers are half-turned look-alikes (its keypoints relabelled) at the
    start and on a stretch: the online track carries the attitude through the stretch, and the
    smoothed track fixes the start as well."""
    from spacepose.config import TrackConfig
    from spacepose.data.records import Camera
    from spacepose.geometry import project_points
    from spacepose.pose import PoseEstimate
    from spacepose.tracking.lookalikes import lookalike_pose, lookalikes_from_config
    from spacepose.tracking.tracker import SequenceTracker

    points = PROBA2_LIKE
    camera = Camera(np.array([[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]]), np.zeros(5), 640, 480)
    cfg = TrackConfig()
    lookalikes = lookalikes_from_config([list(r) for r in cfg.lookalikes], points)
    tracker = SequenceTracker(lookalikes, points, camera, cfg)
    rng = np.random.default_rng(1)
    online = []
    for k in range(120):
        q, t = truth(k)
        keypoints = project_points(q, t, points, camera.K) + rng.normal(scale=0.5, size=(8, 2))
        noisy = quat_multiply(quat_from_axis_angle(rng.normal(size=3), np.radians(0.5) * abs(rng.normal())), q)
        measured = (noisy, t)
        if k < 4 or 40 <= k < 60:  # the network answers with the look-alike: relabelled keypoints
            keypoints = keypoints[lookalikes[2].permutation]
            measured = lookalike_pose(noisy, t, lookalikes[2], points)
        estimate = PoseEstimate(measured[0], measured[1], True, np.ones(8, bool), "", 0.7)
        online.append(tracker.step(0.1 * k, estimate, keypoints, np.ones(8)))

    def error(q: np.ndarray, k: int) -> float:
        return float(np.degrees(rotation_error(q[None], truth(k)[0][None])[0]))

    assert all(error(online[k].q, k) < 5.0 for k in range(10, 120))  # the look-alike stretch is carried through
    assert sum(p.candidate == "lookalike 2" for p in online[40:60]) >= 18
    smoothed = tracker.smoothed(120)
    assert all(error(smoothed[k].q, k) < 5.0 for k in range(120))  # the start too, once the evidence is in
    with pytest.raises(ValueError, match="out of order"):
        tracker.step(5.0, estimate, keypoints, np.ones(8))


def test_fixed_lag_smoothing_uses_no_frame_after_the_lag() -> None:
    """lagged(lag=0) is the online filter; a lag past the end is the full smoother; a frame's
    lagged state does not change when frames beyond its lag are added."""
    from spacepose.config import TrackConfig
    from spacepose.data.records import Camera
    from spacepose.geometry import project_points
    from spacepose.pose import PoseEstimate
    from spacepose.tracking.lookalikes import lookalikes_from_config
    from spacepose.tracking.tracker import SequenceTracker

    camera = Camera(np.array([[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]]), np.zeros(5), 640, 480)
    cfg = TrackConfig()
    lookalikes = lookalikes_from_config([list(r) for r in cfg.lookalikes], PROBA2_LIKE)
    rng = np.random.default_rng(2)
    measurements = []
    for k in range(40):
        q, t = truth(k)
        noisy = quat_multiply(quat_from_axis_angle(rng.normal(size=3), np.radians(1.0) * abs(rng.normal())), q)
        keypoints = project_points(q, t, PROBA2_LIKE, camera.K) + rng.normal(scale=0.5, size=(8, 2))
        measurements.append((0.1 * k, PoseEstimate(noisy, t, True, np.ones(8, bool), "", 0.7), keypoints))

    def run(frames: int) -> SequenceTracker:
        tracker = SequenceTracker(lookalikes, PROBA2_LIKE, camera, cfg)
        online.clear()
        for time_s, estimate, keypoints in measurements[:frames]:
            online.append(tracker.step(time_s, estimate, keypoints, np.ones(8)))
        return tracker

    online: list = []
    full = run(40)
    np.testing.assert_allclose([s.q for s in full.lagged(40, 0)], [p.q for p in online])
    np.testing.assert_allclose([s.q for s in full.lagged(40, 100)], [s.q for s in full.smoothed(40)], atol=1e-12)
    short = run(27)
    np.testing.assert_allclose(short.lagged(27, 7)[19].q, full.lagged(40, 7)[19].q, atol=1e-12)


@pytest.mark.parametrize("confidence, reinitialised", [(0.65, False), (0.95, True)])
def test_unsure_frames_that_disagree_are_coasted_through(confidence: float, reinitialised: bool) -> None:
    """A tumble whose network answers a 20-frame stretch with a pose 144 deg off (no look-alike),
    self-consistent keypoints included: at low confidence the track coasts through it and takes
    up the right answers after it; at high confidence it re-initialises on the new pose after
    reinit_after frames, as a lost track must."""
    from spacepose.config import TrackConfig
    from spacepose.data.records import Camera
    from spacepose.geometry import project_points
    from spacepose.pose import PoseEstimate
    from spacepose.tracking.tracker import SequenceTracker

    camera = Camera(np.array([[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]]), np.zeros(5), 640, 480)
    cfg = TrackConfig()
    tracker = SequenceTracker([], PROBA2_LIKE, camera, cfg)
    wrong_turn = quat_from_axis_angle(np.array([0.6, -0.3, 0.74]), np.radians(144.0))
    rng = np.random.default_rng(3)
    online = []
    for k in range(90):
        q, t = truth(k)
        if 40 <= k < 60:
            q = quat_multiply(q, wrong_turn)
        keypoints = project_points(q, t, PROBA2_LIKE, camera.K) + rng.normal(scale=0.5, size=(8, 2))
        unsure = 40 <= k < 60
        estimate = PoseEstimate(q, t, True, np.ones(8, bool), "", 0.7)
        online.append(tracker.step(0.1 * k, estimate, keypoints, np.full(8, confidence if unsure else 0.97)))

    def error(k: int) -> float:
        return float(np.degrees(rotation_error(online[k].q[None], truth(k)[0][None])[0]))

    if reinitialised:
        assert all(error(k) > 90.0 for k in range(40 + cfg.reinit_after, 60))
    else:
        assert all(error(k) < 5.0 for k in range(10, 60))
        assert not any(online[k].used for k in range(40, 60))
    assert all(error(k) < 5.0 for k in range(60 + cfg.reinit_after, 90))  # back on the truth either way


def test_a_fooled_unsure_start_is_bridged_from_the_sure_frames_when_smoothing() -> None:
    """The network answers the first 25 frames unsure and 150 deg off (no look-alike), then sure
    and right: online the track starts wrong and re-initialises on the reinit_after_unsure-th sure
    frame (no sure frame ever supported it); smoothed, the start is carried back from the sure frames at the
    tracked rates."""
    from spacepose.config import TrackConfig
    from spacepose.data.records import Camera
    from spacepose.geometry import project_points
    from spacepose.pose import PoseEstimate
    from spacepose.tracking.tracker import SequenceTracker

    camera = Camera(np.array([[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]]), np.zeros(5), 640, 480)
    cfg = TrackConfig()
    tracker = SequenceTracker([], PROBA2_LIKE, camera, cfg)
    wrong_turn = quat_from_axis_angle(np.array([0.2, 0.9, -0.4]), np.radians(150.0))
    rng = np.random.default_rng(4)
    online = []
    for k in range(100):
        q, t = truth(k)
        q = quat_multiply(q, wrong_turn) if k < 25 else q
        keypoints = project_points(q, t, PROBA2_LIKE, camera.K) + rng.normal(scale=0.5, size=(8, 2))
        estimate = PoseEstimate(q, t, True, np.ones(8, bool), "", 0.7)
        online.append(tracker.step(0.1 * k, estimate, keypoints, np.full(8, 0.62 if k < 25 else 0.95)))

    def error(q: np.ndarray, k: int) -> float:
        return float(np.degrees(rotation_error(q[None], truth(k)[0][None])[0]))

    assert all(error(online[k].q, k) > 90.0 for k in range(25))
    assert all(error(online[k].q, k) < 5.0 for k in range(24 + cfg.reinit_after_unsure, 100))
    assert not any(p.supported for p in online[:25]) and all(p.supported for p in online[26:])  # the flag to trust
    smoothed, supported = tracker.smoothed_with_support(100)
    assert all(error(smoothed[k].q, k) < 3.0 for k in range(100)) and supported.all()
