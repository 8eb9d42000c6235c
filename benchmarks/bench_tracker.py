"""The cost of the pose filter and its look-alike hypotheses per frame, beside the network.

    OMP_NUM_THREADS=1 python benchmarks/bench_tracker.py

Ten sequences of 150 frames of a constant-rate tumble (Proba-2's keypoint layout, 640x480 camera),
per-frame poses with 0.5 deg noise and keypoints with 0.5 px noise, look-alike (half-turned,
relabelled) answers on two stretches of each: what `spacepose track` does per frame after the
network and PnP (candidates, covariance, gating and updates of every open hypothesis), the
fixed-lag smoothing of the online track over the paper window's 7-frame look-ahead, and the
offline RTS pass. Median of 5 repeats, one thread.
"""

from __future__ import annotations

import statistics
import time

import numpy as np

from spacepose.config import TrackConfig
from spacepose.data.records import Camera
from spacepose.geometry import project_points, quat_from_axis_angle, quat_multiply
from spacepose.pose import PoseEstimate
from spacepose.tracking.lookalikes import lookalike_pose, lookalikes_from_config
from spacepose.tracking.tracker import SequenceTracker

POINTS = np.array([[0.015, 1.08, 0.375], [0.015, 1.08, -0.375], [0.015, -1.08, 0.375], [0.015, -1.08, -0.375],
                   [0.3, 0.35, -0.4], [-0.3, -0.35, -0.4], [0.12, -0.15, 0.68], [0.15, 0.2, -0.55]])
LAG = 7  # the paper window's look-ahead, over which the online track is smoothed
CAMERA = Camera(np.array([[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]]), np.zeros(5), 640, 480)


def sequence(seed: int, frames: int = 150) -> list[tuple[float, PoseEstimate, np.ndarray]]:
    rng = np.random.default_rng(seed)
    axis, rate = rng.normal(size=3), np.radians(rng.uniform(6, 20))
    q0 = quat_from_axis_angle(rng.normal(size=3), rng.uniform(0, np.pi))
    lookalikes = lookalikes_from_config([list(r) for r in TrackConfig().lookalikes], POINTS)
    out = []
    for k in range(frames):
        q = quat_multiply(quat_from_axis_angle(axis, rate * 0.1 * k), q0)
        t = np.array([0.1, -0.1, 9.0 + 0.01 * k])
        keypoints = project_points(q, t, POINTS, CAMERA.K) + rng.normal(scale=0.5, size=(8, 2))
        noisy = quat_multiply(quat_from_axis_angle(rng.normal(size=3), np.radians(0.5) * abs(rng.normal())), q)
        measured = (noisy, t)
        if 30 <= k < 40 or 90 <= k < 95:
            keypoints = keypoints[lookalikes[k % 3].permutation]
            measured = lookalike_pose(noisy, t, lookalikes[k % 3], POINTS)
        out.append((0.1 * k, PoseEstimate(measured[0], measured[1], True, np.ones(8, bool), "", 0.7), keypoints))
    return out


def main() -> None:
    cfg = TrackConfig()
    lookalikes = lookalikes_from_config([list(r) for r in cfg.lookalikes], POINTS)
    data = [sequence(seed) for seed in range(10)]
    frames = sum(len(s) for s in data)
    step_ms, lag_ms, smooth_ms = [], [], []
    for _ in range(5):
        steps = lagging = smoothing = 0.0
        for frames_of_sequence in data:
            tracker = SequenceTracker(lookalikes, POINTS, CAMERA, cfg)
            t0 = time.perf_counter()
            for time_s, estimate, keypoints in frames_of_sequence:
                tracker.step(time_s, estimate, keypoints, np.ones(8))
            t1 = time.perf_counter()
            tracker.lagged(len(frames_of_sequence), LAG)
            t2 = time.perf_counter()
            tracker.smoothed(len(frames_of_sequence))
            steps, lagging, smoothing = steps + t1 - t0, lagging + t2 - t1, smoothing + time.perf_counter() - t2
        step_ms.append(1000 * steps / frames)
        lag_ms.append(1000 * lagging / frames)
        smooth_ms.append(1000 * smoothing / frames)
    step, lag, smooth = (statistics.median(v) for v in (step_ms, lag_ms, smooth_ms))
    print(f"{frames} frames, {len(lookalikes)} look-alikes, ms per frame: filter and hypotheses {step:.3f}; "
          f"+ smoothing over a {LAG}-frame look-ahead (online, paper window) {lag:.3f} = {step + lag:.3f}; "
          f"offline RTS pass {smooth:.3f}")


if __name__ == "__main__":
    main()
