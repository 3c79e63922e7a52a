"""PDM simulation at 10 Hz: trajectory interpolation, batch LQR tracker and kinematic bicycle model
(navsim pdm/simulation/{batch_lqr,batch_kinematic_bicycle,pdm_simulator}.py, with their constants)."""

from __future__ import annotations

import numpy as np

from ...data.geometry import wrap_angle
from .common import DT, NUM_POSES, POSE_DT, STATE_DIM, WHEEL_BASE
from .common import StateIndex as S

INITIAL_CURVATURE_PENALTY = 1e-10


def interpolate_trajectory(
    poses: np.ndarray, start: np.ndarray, num_poses: int = NUM_POSES, pose_dt: float = POSE_DT
) -> np.ndarray:
    """(K, 3) poses at pose_dt.. after the (11,) start state -> (num_poses + 1, 11) states at DT
    (linear in x, y and unwrapped heading; velocities and accelerations left 0 as the tracker ignores them)."""
    poses = np.asarray(poses, np.float64)
    if poses.ndim != 2 or poses.shape[1] != 3 or not np.isfinite(poses).all():
        raise ValueError(f"trajectory must be a finite (K, 3) array of x, y, yaw; got shape {poses.shape}")
    knots = np.concatenate([start[None, :3], poses], 0)
    knots[:, 2] = np.unwrap(knots[:, 2])
    t_knots = np.arange(len(knots)) * pose_dt
    t = np.arange(num_poses + 1) * DT
    out = np.zeros((num_poses + 1, STATE_DIM))
    for i in range(3):
        out[:, i] = np.interp(t, t_knots, knots[:, i])
    out[:, 2] = wrap_angle(out[:, 2])
    return out


def _difference_matrix(n: int) -> np.ndarray:
    """(n, n+1) "banded difference" matrix as nuPlan's _make_banded_difference_matrix builds it: its second
    assignment (-I on the left n columns) overwrites the +1 of every row but the last, so the jerk penalty acts on
    the accelerations themselves."""
    out = -np.eye(n, n + 1)
    out[-1, -1] = 1.0
    return out


def _integrate(initial: np.ndarray, derivatives: np.ndarray) -> np.ndarray:
    """(B,), (B, L-1) -> (B, L) profile: initial + cumulative sum of derivative * DT."""
    return initial[:, None] + np.concatenate([np.zeros_like(initial)[:, None], np.cumsum(derivatives * DT, -1)], -1)


def fit_velocity_curvature(
    poses: np.ndarray, jerk_penalty: float = 1e-4, curvature_rate_penalty: float = 1e-2
) -> tuple[np.ndarray, np.ndarray]:
    """(B, N, 3) poses -> velocity and curvature profiles (B, N-1) by regularised least squares."""
    disp = np.diff(poses[..., :2], axis=1)  # (B, L, 2)
    heading = poses[:, :-1, 2]  # (B, L)
    b, length = heading.shape
    # velocity: disp_k = DT * (v0 + DT * sum_{j<k} a_j) * (cos, sin)(heading_k)
    lower = np.tril(np.ones((length, length)), -1)[:, : length - 1]  # (L, L-1): a_j contributes to k > j
    basis = np.concatenate([np.full((length, 1), DT), DT**2 * lower], 1)  # (L, L)
    direction = np.stack([np.cos(heading), np.sin(heading)], -1)  # (B, L, 2)
    a_mat = (direction[..., None] * basis[None, :, None, :]).reshape(b, 2 * length, length)
    band = _difference_matrix(length - 2)
    reg = np.concatenate([np.zeros((length - 2, 1)), band], 1)
    x = _regularised_lstsq(a_mat, disp.reshape(b, -1), jerk_penalty * reg.T @ reg)
    velocity = _integrate(x[:, 0], x[:, 1:])
    # curvature: dheading_k = DT * v_k * (kappa0 + DT * sum_{j<k} kappa_rate_j)
    dheading = wrap_angle(np.diff(poses[..., 2], axis=1))
    k_mat = basis[None] * velocity[..., None]  # (B, L, L)
    reg_k = curvature_rate_penalty * np.eye(length)
    reg_k[0, 0] = INITIAL_CURVATURE_PENALTY
    xk = _regularised_lstsq(k_mat, dheading, reg_k)
    return velocity, _integrate(xk[:, 0], xk[:, 1:])


def _regularised_lstsq(a: np.ndarray, y: np.ndarray, reg: np.ndarray) -> np.ndarray:
    """argmin |A x - y|^2 + x^T reg x per batch; A (B, M, L), y (B, M) -> (B, L), products in navsim's order
    (batch_lqr_utils.py: pinv(A^T A + reg) A^T, then y)."""
    at = a.transpose(0, 2, 1)
    return np.einsum("bij,bj->bi", np.linalg.pinv(at @ a + reg) @ at, y)


class BatchLQRTracker:
    """LQR tracker of a batch of reference trajectories (nuPlan / navsim defaults)."""

    def __init__(
        self,
        q_longitudinal: float = 10.0,
        r_longitudinal: float = 1.0,
        q_lateral: tuple[float, float, float] = (1.0, 10.0, 0.0),
        r_lateral: float = 1.0,
        tracking_horizon: int = 10,
        jerk_penalty: float = 1e-4,
        curvature_rate_penalty: float = 1e-2,
        stopping_gain: float = 0.5,
        stopping_velocity: float = 0.2,
    ):
        self.q_lon, self.r_lon = q_longitudinal, r_longitudinal
        self.q_lat, self.r_lat = np.diag(q_lateral), r_lateral
        self.horizon = tracking_horizon
        self.penalties = (jerk_penalty, curvature_rate_penalty)
        self.stopping_gain, self.stopping_velocity = stopping_gain, stopping_velocity

    def reset(self, reference: np.ndarray) -> None:
        """Fit the velocity / curvature profiles of (B, N, 11) reference states once."""
        self.reference = reference
        self.velocity, self.curvature = fit_velocity_curvature(reference[..., :3], *self.penalties)

    def command(self, t: int, state: np.ndarray) -> np.ndarray:
        """(B, 11) state at iteration t -> (B, 2) acceleration and steering-rate commands."""
        ref = self.reference[:, t]
        dx, dy = state[:, S.X] - ref[:, S.X], state[:, S.Y] - ref[:, S.Y]
        lateral = np.stack(
            [
                -dx * np.sin(ref[:, S.HEADING]) + dy * np.cos(ref[:, S.HEADING]),
                wrap_angle(state[:, S.HEADING] - ref[:, S.HEADING]),
                state[:, S.STEERING_ANGLE],
            ],
            -1,
        )
        v0 = state[:, S.VELOCITY_X]
        v_ref, kappa = self._reference_profiles(t)
        stop = (v_ref <= self.stopping_velocity) & (v0 <= self.stopping_velocity)
        b_lon = self.horizon * DT
        accel = np.where(
            stop,
            -self.stopping_gain * (v0 - v_ref),
            -b_lon * self.q_lon * (v0 - v_ref) / (b_lon**2 * self.q_lon + self.r_lon),
        )
        velocity_profile = v0[:, None] + accel[:, None] * DT * np.ones(self.horizon)  # (B, H), held acceleration
        steer_rate = np.where(stop, 0.0, self._lateral(lateral, velocity_profile, kappa))
        return np.stack([accel, steer_rate], -1)

    def _reference_profiles(self, t: int) -> tuple[np.ndarray, np.ndarray]:
        n = self.velocity.shape[1]
        ref_idx = min(t + self.horizon, n - 1)
        kappa = np.repeat(self.curvature[:, ref_idx : ref_idx + 1], self.horizon, 1)  # pad with the last value
        kappa[:, : ref_idx - t] = self.curvature[:, t:ref_idx]
        return self.velocity[:, ref_idx], kappa

    def _lateral(self, x0: np.ndarray, velocity: np.ndarray, kappa: np.ndarray) -> np.ndarray:
        """Roll the linearised [lateral, heading, steering] errors over the horizon; one-step LQR on the result.

        Each step is x' = A_k x + B u + g_k with A_k = I + v dt e01 + v dt / L e12, B = dt e2, g_k = -v kappa dt e1;
        the recursions below apply it to the zero-input error and to the input gain column."""
        err = x0.T.copy()  # (3, B)
        gain = np.zeros_like(err)
        for k in range(self.horizon):
            v_dt = velocity[:, k] * DT
            for vec, extra in ((err, -v_dt * kappa[:, k]), (gain, 0.0)):
                vec[0] += v_dt * vec[1]
                vec[1] += v_dt / WHEEL_BASE * vec[2] + extra
            gain[2] += DT
        err[1:] = wrap_angle(err[1:])
        q = np.diag(self.q_lat)[:, None]
        return -(gain * q * err).sum(0) / ((gain * q * gain).sum(0) + self.r_lat)


class BatchKinematicBicycle:
    """Rear-axle kinematic bicycle with first-order actuator lags, Euler-integrated."""

    def __init__(self, max_steering: float = np.pi / 3, accel_tc: float = 0.2, steering_tc: float = 0.05):
        self.max_steering, self.accel_tc, self.steering_tc = max_steering, accel_tc, steering_tc

    def propagate(self, state: np.ndarray, command: np.ndarray, dt: float = DT) -> np.ndarray:
        """(B, 11) state, (B, 2) [accel, steering rate] command -> (B, 11) next state."""
        accel = state[:, S.ACCELERATION_X] + dt / (dt + self.accel_tc) * (command[:, 0] - state[:, S.ACCELERATION_X])
        steer = state[:, S.STEERING_ANGLE]
        steer_ideal = steer + dt * command[:, 1]
        steer_rate = dt / (dt + self.steering_tc) * (steer_ideal - steer) / dt
        v, h = state[:, S.VELOCITY_X], state[:, S.HEADING]
        out = state.copy()
        out[:, S.X] += dt * v * np.cos(h)
        out[:, S.Y] += dt * v * np.sin(h)
        out[:, S.HEADING] = wrap_angle(h + dt * v * np.tan(steer) / WHEEL_BASE)
        out[:, S.VELOCITY_X] = v + dt * accel
        out[:, S.VELOCITY_Y] = 0.0
        out[:, S.ACCELERATION_X], out[:, S.ACCELERATION_Y] = accel, 0.0
        out[:, S.STEERING_ANGLE] = np.clip(steer + dt * steer_rate, -self.max_steering, self.max_steering)
        out[:, S.STEERING_RATE] = steer_rate
        out[:, S.ANGULAR_VELOCITY] = out[:, S.VELOCITY_X] * np.tan(out[:, S.STEERING_ANGLE]) / WHEEL_BASE
        out[:, S.ANGULAR_ACCELERATION] = (out[:, S.ANGULAR_VELOCITY] - state[:, S.ANGULAR_VELOCITY]) / dt
        return out


def simulate(reference: np.ndarray, start: np.ndarray) -> np.ndarray:
    """Track (B, N, 11) reference states from the (11,) start state -> (B, N, 11) simulated states."""
    tracker, model = BatchLQRTracker(), BatchKinematicBicycle()
    tracker.reset(reference)
    out = np.zeros_like(reference)
    out[:, 0] = start
    for t in range(1, reference.shape[1]):
        out[:, t] = model.propagate(out[:, t - 1], tracker.command(t - 1, out[:, t - 1]))
    return out
