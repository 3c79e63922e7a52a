"""Comfort checks on simulated states (nuPlan bounds, navsim pdm_comfort_metrics.py).

v1 (navsim v1.1) smooths accelerations over the whole horizon (window n_time); v2 (navsim main, history comfort)
uses window 8 for accelerations and 15 for the jerk derivative, and reads the longitudinal / lateral accelerations
at the vehicle centre (the magnitude stays at the rear axle). Two-frame extended comfort (v2) compares features of
the rear-axle states."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import savgol_filter

from .common import DT, REAR_AXLE_TO_CENTER
from .common import StateIndex as S

MIN_LON_ACCEL, MAX_LON_ACCEL = -4.05, 2.40  # m/s^2
MAX_ABS_LAT_ACCEL = 4.89  # m/s^2
MAX_ABS_JERK = 8.37  # m/s^3, jerk of the acceleration magnitude
MAX_ABS_LON_JERK = 4.13  # m/s^3
MAX_ABS_YAW_ACCEL = 1.93  # rad/s^2
MAX_ABS_YAW_RATE = 0.95  # rad/s
# Two-frame extended comfort: RMS bounds of the frame-to-frame differences.
EC_BOUNDS = {"acceleration": 0.7, "jerk": 0.5, "yaw_rate": 0.1, "yaw_accel": 0.1}
DECIMALS = 8
YAW_WINDOW = 5  # the official yaw-rate extractor never passes its window through


@dataclass(frozen=True)
class Windows:
    """Savitzky-Golay windows (None: the whole horizon, n_time); ``centre``: x / y accelerations at the box centre."""

    accel: int | None
    jerk: int | None
    centre: bool = False


V1_WINDOWS = Windows(accel=None, jerk=None)
V2_WINDOWS = Windows(accel=8, jerk=15, centre=True)


def _savgol(y: np.ndarray, window: int, poly: int, deriv: int = 0) -> np.ndarray:
    window = min(window, y.shape[-1])
    return savgol_filter(y, window_length=window, polyorder=poly, deriv=deriv, delta=DT, axis=-1)


def _acceleration(states: np.ndarray, coordinate: str, window: int = 8, centre: bool = False) -> np.ndarray:
    """(B, T, 11) -> (B, T) smoothed acceleration along 'x', 'y' (at the centre if ``centre``) or its 'magnitude'."""
    ax, ay = states[..., S.ACCELERATION_X], states[..., S.ACCELERATION_Y]
    if centre and coordinate != "magnitude":  # navsim main _extract_ego_acceleration
        shifted = to_center(states)
        ax, ay = shifted[..., S.ACCELERATION_X], shifted[..., S.ACCELERATION_Y]
    acc = {"x": ax, "y": ay, "magnitude": np.hypot(ax, ay)}[coordinate]
    return np.round(_savgol(acc, window, 2), DECIMALS)


def _jerk(states: np.ndarray, coordinate: str, window: int) -> np.ndarray:
    return np.round(_savgol(_acceleration(states, coordinate), window, 2, deriv=1), DECIMALS)


def _yaw_derivative(states: np.ndarray, order: int, poly: int = 2) -> np.ndarray:
    heading = np.unwrap(states[..., S.HEADING], axis=-1)
    return np.round(_savgol(heading, YAW_WINDOW, poly, deriv=order), DECIMALS)


def _within(values: np.ndarray, low: float, high: float) -> np.ndarray:
    return ((values > low) & (values < high)).all(-1)


def comfort_checks(states: np.ndarray, windows: Windows = V1_WINDOWS) -> np.ndarray:
    """(B, T, 11) states at DT -> (B, 6) bool: lon accel, lat accel, jerk, lon jerk, yaw accel, yaw rate."""
    n = states.shape[1]
    acc_w, jerk_w = windows.accel or n, windows.jerk or n
    return np.stack(
        [
            _within(_acceleration(states, "x", acc_w, windows.centre), MIN_LON_ACCEL, MAX_LON_ACCEL),
            _within(_acceleration(states, "y", acc_w, windows.centre), -MAX_ABS_LAT_ACCEL, MAX_ABS_LAT_ACCEL),
            _within(_jerk(states, "magnitude", jerk_w), -MAX_ABS_JERK, MAX_ABS_JERK),
            _within(_jerk(states, "x", jerk_w), -MAX_ABS_LON_JERK, MAX_ABS_LON_JERK),
            _within(_yaw_derivative(states, 2, poly=3), -MAX_ABS_YAW_ACCEL, MAX_ABS_YAW_ACCEL),
            _within(_yaw_derivative(states, 1), -MAX_ABS_YAW_RATE, MAX_ABS_YAW_RATE),
        ],
        -1,
    )


def to_center(states: np.ndarray) -> np.ndarray:
    """Accelerations shifted from the rear axle to the box centre by navsim main's get_acceleration_shifted
    (pdm_geometry_utils.py): a + d * omega^2 + d * alpha with d = (rear axle -> centre, 0), so only the longitudinal
    component moves, by d (omega^2 + alpha) (not the rigid-body a - omega^2 d, alpha x d; kept as the official)."""
    out = states.copy()
    omega, alpha = states[..., S.ANGULAR_VELOCITY], states[..., S.ANGULAR_ACCELERATION]
    out[..., S.ACCELERATION_X] += REAR_AXLE_TO_CENTER * (omega**2 + alpha)
    return out


def two_frame_comfort(current: np.ndarray, previous: np.ndarray, delta_s: float) -> np.ndarray:
    """EC of (B, T, 11) current and previous-frame simulations started ``delta_s`` apart -> (B,) bool."""
    if not 0.0 < delta_s < 0.55:
        raise ValueError(f"two-frame comfort needs frames 0 < dt < 0.55 s apart, got {delta_s:.3f} s")
    k = int(round(delta_s / DT))
    return extended_comfort(current[:, :-k], previous[:, k:])  # the same absolute times


def extended_comfort(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(B, T, 11) states of two plans over the same times -> (B,) bool: RMS feature differences within EC_BOUNDS
    (navsim main ego_is_two_frame_extended_comfort)."""
    ok = np.ones(len(a), bool)
    for name, bound in EC_BOUNDS.items():
        diff = ec_features(a, name) - ec_features(b, name)
        ok &= np.sqrt((diff**2).mean(-1)) <= bound
    return ok


def ec_features(states: np.ndarray, name: str) -> np.ndarray:
    """(B, T, 11) rear-axle states -> (B, T) EC feature (pdm_comfort_metrics.extract_features)."""
    if name == "acceleration":
        return _acceleration(states, "magnitude")
    if name == "jerk":
        return _jerk(states, "magnitude", 15)
    return _yaw_derivative(states, 1 if name == "yaw_rate" else 2)  # poly 2 for both, as the official EC
