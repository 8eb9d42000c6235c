"""Relative trajectories like SPADES': smooth splines (about 80 %) and helices (about 20 %).

A trajectory gives the pose of the body in the camera, ``p_cam = R(q) p_body + t``, at any time in
seconds (so motion blur can sample inside an exposure). Positions are built in "view coordinates"
(a, b, d): the line-of-sight direction (a, b, 1) / |(a, b, 1)| (a = x/z, b = y/z) and the range
d = |t| in metres, so bounding |a|, |b| keeps the target in view and bounding d keeps its range.

- Spline: a uniform cubic B-spline through random control points in (a, b, d). A B-spline stays in
  the convex hull of its control points, so range and image position stay inside the sampled box
  without clipping (clipping would break smoothness).
- Helix: the line of sight circles an off-axis centre while the range changes linearly.
- Attitude: a torque-free-like tumble, a spin about a body axis plus a slower precession about a
  camera-fixed axis: ``q(t) = Exp(n_p w_p t) * q0 * Exp(n_s w_s t)``.

Each sequence is drawn in one distance bin (close / mid / far, see ``DISTANCE_BINS``): its range
stays inside the bin for the frames of the sequence.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spacepose import geometry

# Motion speeds do not depend on the sequence length: spline control points are SEGMENT_S apart and
# helices turn and approach at rates set for a SPADES-long (~60 s) sequence.
SEGMENT_S = 6.0
HELIX_REFERENCE_S = 60.0

# Range thresholds (m) between the bins; the bins split SPADES' 3.5..12 m into near-equal thirds.
DISTANCE_THRESHOLDS_M = (6.0, 9.0)
DISTANCE_BINS = ("close", "mid", "far")


def distance_bin(range_m: float, thresholds: tuple[float, float] = DISTANCE_THRESHOLDS_M) -> str:
    """'close' below thresholds[0], 'far' from thresholds[1], else 'mid'."""
    if range_m < thresholds[0]:
        return "close"
    if range_m < thresholds[1]:
        return "mid"
    return "far"


def bin_interval(name: str, range_m: tuple[float, float], thresholds: tuple[float, float]) -> tuple[float, float]:
    """The range interval (m) of a distance bin, clipped to the generator's overall range."""
    lo, hi = range_m
    edges = {"close": (lo, thresholds[0]), "mid": (thresholds[0], thresholds[1]), "far": (thresholds[1], hi)}
    a, b = edges[name]
    a, b = max(a, lo), min(b, hi)
    if b <= a:
        raise ValueError(f"distance bin {name!r} is empty for range {range_m} and thresholds {thresholds}")
    return a, b


@dataclass(frozen=True)
class TrajectoryLimits:
    """Where a trajectory may go: range (m), distance-bin thresholds (m), and the largest
    line-of-sight offsets |x/z| <= max_a, |y/z| <= max_b of the body origin."""

    range_m: tuple[float, float] = (3.5, 12.0)
    thresholds_m: tuple[float, float] = DISTANCE_THRESHOLDS_M
    max_a: float = 0.25
    max_b: float = 0.15
    rotation_rate_deg_s: tuple[float, float] = (1.0, 6.0)
    helix_fraction: float = 0.2


def _view_to_position(abd: np.ndarray) -> np.ndarray:
    """(..., 3) view coordinates (a, b, d) -> (..., 3) camera-frame positions (m)."""
    a, b, d = abd[..., 0], abd[..., 1], abd[..., 2]
    ray = np.stack([a, b, np.ones_like(a)], axis=-1)
    return d[..., None] * ray / np.linalg.norm(ray, axis=-1, keepdims=True)


def _bspline(control: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Uniform cubic B-spline of (n, k) control points at parameters s in [0, n - 3] -> (T, k)."""
    n = control.shape[0]
    s = np.clip(np.asarray(s, dtype=np.float64), 0.0, n - 3.0)
    seg = np.minimum(np.floor(s).astype(int), n - 4)
    u = (s - seg)[:, None]
    basis = [
        (1 - u) ** 3 / 6.0,
        (3 * u**3 - 6 * u**2 + 4) / 6.0,
        (-3 * u**3 + 3 * u**2 + 3 * u + 1) / 6.0,
        u**3 / 6.0,
    ]
    return sum(b * control[seg + i] for i, b in enumerate(basis))


@dataclass(frozen=True)
class Tumble:
    """Attitude q(t) = Exp(precession_axis * precession_rate * t) * q0 * Exp(spin_axis * spin_rate * t).

    q0: (4,) xyzw at t = 0; precession_axis: (3,) unit, camera frame; spin_axis: (3,) unit, body
    frame; rates in rad/s.
    """

    q0: np.ndarray
    precession_axis: np.ndarray
    precession_rate: float
    spin_axis: np.ndarray
    spin_rate: float

    def at(self, times: np.ndarray) -> np.ndarray:
        times = np.asarray(times, dtype=np.float64)
        precession = geometry.quat_from_axis_angle(
            np.broadcast_to(self.precession_axis, times.shape + (3,)), self.precession_rate * times
        )
        spin = geometry.quat_from_axis_angle(np.broadcast_to(self.spin_axis, times.shape + (3,)), self.spin_rate * times)
        q = geometry.quat_multiply(geometry.quat_multiply(precession, self.q0), spin)
        return geometry.quat_normalize(q)


@dataclass(frozen=True)
class Trajectory:
    """A relative motion over [0, duration] s; ``pose_at`` evaluates it at any times.

    kind: "spline" or "helix"; for splines ``control`` holds (n, 3) view-coordinate control points,
    SEGMENT_S apart from time -pad; for helices ``helix`` holds (a_c, b_c, r_a, r_b, phase, turns,
    d0, d1): ``turns`` turns and a range going from d0 to d1 over HELIX_REFERENCE_S (or the
    duration, if longer).
    """

    kind: str
    duration: float
    tumble: Tumble
    control: np.ndarray | None = None
    helix: tuple[float, ...] | None = None
    pad: float = 1.0

    def view_coordinates(self, times: np.ndarray) -> np.ndarray:
        times = np.asarray(times, dtype=np.float64).ravel()
        if self.kind == "spline":
            return _bspline(self.control, (times + self.pad) / SEGMENT_S)
        a_c, b_c, r_a, r_b, phase, turns, d0, d1 = self.helix
        frac = times / max(self.duration, HELIX_REFERENCE_S)
        angle = phase + 2.0 * np.pi * turns * frac
        return np.stack([a_c + r_a * np.cos(angle), b_c + r_b * np.sin(angle), d0 + (d1 - d0) * frac], axis=-1)

    def pose_at(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(T,) seconds -> q (T, 4) xyzw and t (T, 3) metres, body in camera."""
        times = np.asarray(times, dtype=np.float64).ravel()
        return self.tumble.at(times), _view_to_position(self.view_coordinates(times))


def _random_unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def _random_quaternion(rng: np.random.Generator) -> np.ndarray:
    """Uniform on SO(3) (a normalised 4D Gaussian)."""
    return geometry.quat_normalize(rng.normal(size=4))


def sample_tumble(rng: np.random.Generator, rate_deg_s: tuple[float, float]) -> Tumble:
    """A random attitude and tumble whose spin rate is uniform in ``rate_deg_s`` (deg/s); the
    precession is slower (0 to 0.5 of the spin)."""
    spin = np.deg2rad(rng.uniform(*rate_deg_s))
    return Tumble(
        q0=_random_quaternion(rng),
        precession_axis=_random_unit(rng),
        precession_rate=float(spin * rng.uniform(0.0, 0.5)),
        spin_axis=_random_unit(rng),
        spin_rate=float(spin),
    )


def sample_trajectory(
    rng: np.random.Generator, duration: float, bin_name: str, limits: TrajectoryLimits, kind: str | None = None
) -> Trajectory:
    """Draw one trajectory of ``duration`` s in the distance bin ``bin_name``.

    kind: "spline", "helix" or None (helix with probability ``limits.helix_fraction``).
    """
    d_lo, d_hi = bin_interval(bin_name, limits.range_m, limits.thresholds_m)
    if kind is None:
        kind = "helix" if rng.uniform() < limits.helix_fraction else "spline"
    tumble = sample_tumble(rng, limits.rotation_rate_deg_s)
    if kind == "spline":
        pad = 1.0
        # Control points SEGMENT_S apart: smooth at 10 Hz, yet varied within a long sequence.
        n = 3 + max(1, int(np.ceil((duration + 2 * pad) / SEGMENT_S)))
        control = np.stack(
            [
                rng.uniform(-limits.max_a, limits.max_a, n),
                rng.uniform(-limits.max_b, limits.max_b, n),
                rng.uniform(d_lo, d_hi, n),
            ],
            axis=1,
        )
        return Trajectory("spline", duration, tumble, control=control, pad=pad)
    if kind == "helix":
        # The circle plus its centre stays inside the same |a| <= max_a, |b| <= max_b box.
        r_a = rng.uniform(0.3, 0.7) * limits.max_a
        r_b = rng.uniform(0.3, 0.7) * limits.max_b
        a_c = rng.uniform(-1, 1) * (limits.max_a - r_a)
        b_c = rng.uniform(-1, 1) * (limits.max_b - r_b)
        d0, d1 = rng.uniform(d_lo, d_hi, 2)
        turns = rng.uniform(0.5, 2.0) * rng.choice([-1.0, 1.0])
        helix = (a_c, b_c, r_a, r_b, rng.uniform(0, 2 * np.pi), turns, d0, d1)
        return Trajectory("helix", duration, tumble, helix=tuple(float(x) for x in helix))
    raise ValueError(f"unknown trajectory kind {kind!r}; expected spline or helix")
