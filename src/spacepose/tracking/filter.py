"""A pose filter on SE(3): error-state (multiplicative) EKF, constant angular and linear velocity.

State: attitude q (xyzw, body -> camera, ``p_cam = R(q) p_body + t``), angular velocity w (rad/s,
camera axes: ``R(t + dt) = Exp(w dt) R(t)``), position t (m) and velocity v (m/s), camera axes. The
filter's covariance P (12 x 12) is over the error state (dtheta, dw, dt, dv), the attitude error
being a left rotation vector: ``R_true = Exp(dtheta) R_hat``.

Prediction over dt: q <- Exp(w dt) q, t <- t + v dt; the errors move by F = [[R(w dt), dt I, 0, 0],
[0, I, 0, 0], [0, 0, I, dt I], [0, 0, 0, I]] (first order in dtheta) and gain the process noise of
white angular and linear acceleration of spectral densities ``angular_accel`` (rad/s^2)^2 s and
``linear_accel`` (m/s^2)^2 s: per axis [[dt^3/3, dt^2/2], [dt^2/2, dt]] times the density.

Update with a measured pose (q_m, t_m) and its covariance (6 x 6 over (dtheta, dt)): the residual
r = (Log(R_m R_hat^T), t_m - t_hat) against H = [[I, 0, 0, 0], [0, 0, I, 0]]; the squared
Mahalanobis distance d2 = r^T S^-1 r (S = H P H^T + R_m) gates it (``gate``: a chi-square quantile
with 6 degrees of freedom); Joseph-form covariance update.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from spacepose.geometry import (
    quat_inverse,
    quat_multiply,
    quat_normalize,
    quat_to_matrix,
    quat_to_rotvec,
    rotvec_to_quat,
)

CHI2_6DOF_999 = 22.458  # chi-square quantile, 6 degrees of freedom, p = 0.999

_H = np.zeros((6, 12))
_H[:3, :3] = np.eye(3)
_H[3:, 6:9] = np.eye(3)


@dataclass
class FilterState:
    """The filter's estimate: q (4,) xyzw, w (3,) rad/s, t (3,) m, v (3,) m/s, P (12, 12)."""

    q: np.ndarray
    w: np.ndarray
    t: np.ndarray
    v: np.ndarray
    P: np.ndarray = field(repr=False)

    def copy(self) -> "FilterState":
        return FilterState(self.q.copy(), self.w.copy(), self.t.copy(), self.v.copy(), self.P.copy())


def initial_state(q: np.ndarray, t: np.ndarray, measurement_cov: np.ndarray, angular_rate_sigma: float,
                  linear_rate_sigma: float) -> FilterState:
    """A state at a measured pose, at rest, with the measurement's covariance and velocity standard
    deviations ``angular_rate_sigma`` (rad/s) and ``linear_rate_sigma`` (m/s)."""
    P = np.zeros((12, 12))
    P[np.ix_([0, 1, 2, 6, 7, 8], [0, 1, 2, 6, 7, 8])] = measurement_cov
    P[3:6, 3:6] = np.eye(3) * angular_rate_sigma**2
    P[9:12, 9:12] = np.eye(3) * linear_rate_sigma**2
    return FilterState(quat_normalize(np.asarray(q, float)), np.zeros(3), np.asarray(t, float).copy(), np.zeros(3), P)


def transition(w: np.ndarray, dt: float) -> np.ndarray:
    """(12, 12) first-order propagation of the error state over ``dt`` at angular velocity ``w``."""
    F = np.eye(12)
    F[:3, :3] = quat_to_matrix(rotvec_to_quat(np.asarray(w, float) * dt))
    F[:3, 3:6] = dt * np.eye(3)
    F[6:9, 9:12] = dt * np.eye(3)
    return F


def predict(state: FilterState, dt: float, angular_accel: float, linear_accel: float) -> FilterState:
    """The state ``dt`` seconds later under constant velocities (module docstring)."""
    turn = rotvec_to_quat(state.w * dt)
    F = transition(state.w, dt)
    Q = np.zeros((12, 12))
    eye = np.eye(3)
    for density, pos in ((angular_accel, 0), (linear_accel, 6)):
        vel = pos + 3
        Q[pos:vel, pos:vel] = density * dt**3 / 3 * eye
        Q[pos:vel, vel:vel + 3] = Q[vel:vel + 3, pos:vel] = density * dt**2 / 2 * eye
        Q[vel:vel + 3, vel:vel + 3] = density * dt * eye
    return FilterState(quat_normalize(quat_multiply(turn, state.q)), state.w.copy(), state.t + state.v * dt,
                       state.v.copy(), F @ state.P @ F.T + Q)


def extrapolate(state: FilterState, dt: float) -> FilterState:
    """The mean state carried ``dt`` seconds (either way) at its constant rates; the covariance is
    kept as it is (a stand-in where no measurement supports the frame, not a filter estimate)."""
    turn = rotvec_to_quat(state.w * dt)
    return FilterState(quat_normalize(quat_multiply(turn, state.q)), state.w.copy(), state.t + state.v * dt,
                       state.v.copy(), state.P.copy())


def difference(a: FilterState, b: FilterState) -> np.ndarray:
    """(12,) the error state that takes ``b`` to ``a``: (Log(R_a R_b^T), w_a - w_b, t_a - t_b, v_a - v_b)."""
    rotation = quat_to_rotvec(quat_normalize(quat_multiply(a.q, quat_inverse(b.q))))
    return np.concatenate([rotation, a.w - b.w, a.t - b.t, a.v - b.v])


def compose(state: FilterState, delta: np.ndarray, P: np.ndarray) -> FilterState:
    """``state`` moved by the error state ``delta`` (12,), with covariance ``P``."""
    q = quat_normalize(quat_multiply(rotvec_to_quat(delta[:3]), state.q))
    return FilterState(q, state.w + delta[3:6], state.t + delta[6:9], state.v + delta[9:12], P)


def smooth(filtered: list[FilterState], predicted: list[FilterState | None], dts: list[float]) -> list[FilterState]:
    """Rauch-Tung-Striebel smoothing of one track: ``filtered[k]`` the estimate after frame k,
    ``predicted[k]`` the prediction into frame k from k - 1 (None for the first), ``dts[k]`` the
    time from frame k - 1 to k. Returns the smoothed estimates, each using every frame of the track."""
    smoothed = [filtered[-1]]
    for k in range(len(filtered) - 2, -1, -1):
        after, ahead = smoothed[0], predicted[k + 1]
        F = transition(filtered[k].w, dts[k + 1])
        gain = np.linalg.solve(ahead.P, F @ filtered[k].P).T  # P_f F^T P_p^-1 (both symmetric)
        P = filtered[k].P + gain @ (after.P - ahead.P) @ gain.T
        smoothed.insert(0, compose(filtered[k], gain @ difference(after, ahead), 0.5 * (P + P.T)))
    return smoothed


def residual(state: FilterState, q: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(6,) the measured pose's error against the state: left rotation vector (rad), then metres."""
    rotation = quat_to_rotvec(quat_normalize(quat_multiply(quat_normalize(np.asarray(q, float)), quat_inverse(state.q))))
    return np.concatenate([rotation, np.asarray(t, float) - state.t])


def mahalanobis(state: FilterState, q: np.ndarray, t: np.ndarray, measurement_cov: np.ndarray) -> float:
    """Squared Mahalanobis distance of a measured pose from the state's prediction."""
    r = residual(state, q, t)
    S = _H @ state.P @ _H.T + measurement_cov
    return float(r @ np.linalg.solve(S, r))


def mahalanobis_many(state: FilterState, q: np.ndarray, t: np.ndarray, measurement_cov: np.ndarray) -> np.ndarray:
    """(C,) squared Mahalanobis distances of C measured poses q (C, 4), t (C, 3) sharing one
    covariance (a pose and its look-alikes): one inverse for all."""
    rotation = quat_to_rotvec(quat_normalize(quat_multiply(quat_normalize(q), quat_inverse(state.q))))
    r = np.concatenate([rotation, t - state.t], axis=-1)
    S = _H @ state.P @ _H.T + measurement_cov
    return np.einsum("ci,ci->c", r, np.linalg.solve(S, r.T).T)


def update(state: FilterState, q: np.ndarray, t: np.ndarray, measurement_cov: np.ndarray) -> FilterState:
    """The state corrected by a measured pose (no gating here: ``mahalanobis`` decides)."""
    r = residual(state, q, t)
    S = _H @ state.P @ _H.T + measurement_cov
    gain = np.linalg.solve(S, _H @ state.P).T  # P H^T S^-1 (S and P symmetric)
    delta = gain @ r
    keep = np.eye(12) - gain @ _H
    P = keep @ state.P @ keep.T + gain @ measurement_cov @ gain.T
    q_new = quat_normalize(quat_multiply(rotvec_to_quat(delta[:3]), state.q))
    return FilterState(q_new, state.w + delta[3:6], state.t + delta[6:9], state.v + delta[9:12], 0.5 * (P + P.T))
