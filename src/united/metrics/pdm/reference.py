"""PDM-Closed-style reference (navsim PDMClosedPlanner): IDM along the route centerline at five speed
fractions and three lateral offsets, each simulated, the best by its own PDM score kept.

Approximations (the paper and the schema are silent): the lead object is found by projecting object
outlines onto the centerline (corridor = ego width around each offset) instead of shapely corridor
queries, and the target speed is the 15 m/s fallback since the schema carries no speed limits."""

from __future__ import annotations

from typing import Callable

import numpy as np

from .common import DT, EGO_FRONT_LENGTH, EGO_WIDTH, NUM_POSES, STATE_DIM
from .geometry import box_coords, interpolate_polyline, project_on_polyline
from .scenario import PDMScenario, Tracks
from .simulation import simulate

SPEED_FRACTIONS = np.array([0.2, 0.4, 0.6, 0.8, 1.0])
LATERAL_OFFSETS = np.array([-1.0, 0.0, 1.0])
FALLBACK_SPEED = 15.0  # m/s
MIN_GAP, HEADWAY, ACCEL_MAX, DECEL_MAX = 1.0, 1.5, 1.5, 3.0  # m, s, m/s^2, m/s^2
IDM_DELTA = 4.0
CROP_AHEAD = 100.0  # m of centerline kept ahead of the ego: 4 s at 15 m/s plus margin


def constant_velocity_tracks(tracks: Tracks, steps: int) -> Tracks:
    """The objects present now, moved along their heading at their current speed (PDM-Closed's forecast)."""
    now = np.isfinite(tracks.boxes[0, :, 0])
    boxes = np.repeat(tracks.boxes[:1, now], steps, 0)  # (S, M, 5)
    speed = np.repeat(tracks.speed[:1, now], steps, 0)
    travel = speed * (np.arange(steps) * DT)[:, None]
    boxes[..., 0] += travel * np.cos(boxes[..., 2])
    boxes[..., 1] += travel * np.sin(boxes[..., 2])
    return Tracks([t for t, k in zip(tracks.tokens, now) if k], boxes, speed, tracks.is_agent[now])


def _obstacles(scenario: PDMScenario, tracks: Tracks) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Objects for the IDM: centres (S, M, 2), outline offsets from the centre (S, M, K, 2), speeds (S, M).

    Tracks first (absent ones parked far away), then the red lights of now as stationary obstacles."""
    x, y, yaw, length, width = np.moveaxis(np.nan_to_num(tracks.boxes, nan=1e6), -1, 0)
    centres = np.stack([x, y], -1)
    offsets = box_coords(np.zeros_like(x), np.zeros_like(y), yaw, length, width)  # (S, M, 4, 2)
    speed = tracks.speed
    red = [p for p, on in zip(scenario.red_lights, scenario.red_light_active[0]) if on]
    if red:  # outlines padded to a common vertex count by repeating the last vertex
        k = max(len(p) for p in red)
        outlines = np.stack([np.concatenate([p, np.repeat(p[-1:], k - len(p), 0)]) for p in red])  # (R, k, 2)
        red_centres = outlines.mean(1)
        steps = len(centres)
        offsets = np.concatenate([np.concatenate([offsets, np.repeat(offsets[..., -1:, :], max(k - 4, 0), -2)], -2),
                                  np.broadcast_to(outlines - red_centres[:, None], (steps, *outlines.shape))], 1)
        centres = np.concatenate([centres, np.broadcast_to(red_centres, (steps, *red_centres.shape))], 1)
        speed = np.concatenate([speed, np.zeros((steps, len(red)))], 1)
    return centres, offsets, speed


def _path_coordinates(line: np.ndarray, centres: np.ndarray, offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Arc length / lateral offset (S, M, K) of object outlines: the centre is projected exactly, the outline
    offsets are rotated into the path frame at the centre's foot point (exact on straight stretches)."""
    s_c, d_c = project_on_polyline(centres, line)
    heading = interpolate_polyline(line, s_c)[..., 2][..., None]  # (S, M, 1)
    c, sn = np.cos(heading), np.sin(heading)
    along = c * offsets[..., 0] + sn * offsets[..., 1]
    across = -sn * offsets[..., 0] + c * offsets[..., 1]
    return s_c[..., None] + along, d_c[..., None] + across


def _lead(s: np.ndarray, d: np.ndarray, progress: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gap from the ego front to the nearest object in the ego-width corridor and its index (-1: none).

    ``s``, ``d``: (M, K) arc length / lateral offset of the object outlines relative to the path; progress (F,)."""
    in_corridor = (d.max(-1) > -EGO_WIDTH / 2) & (d.min(-1) < EGO_WIDTH / 2)
    ahead = in_corridor[None] & (s.max(-1)[None] > progress[:, None])  # (F, M), not behind the rear axle
    gap = np.where(ahead, np.maximum(s.min(-1)[None] - (progress[:, None] + EGO_FRONT_LENGTH), 0.0), np.inf)
    idx = gap.argmin(-1) if gap.shape[1] else np.zeros(len(gap), np.int64)
    best = gap[np.arange(len(gap)), idx] if gap.shape[1] else np.full(len(gap), np.inf)
    return best, np.where(np.isfinite(best), idx, -1)


def _idm_progress(s_obj: np.ndarray, d_obj: np.ndarray, speeds: np.ndarray, s0: float, v0: float, end: float
                  ) -> np.ndarray:
    """(F, T) progress of IDM followers with targets SPEED_FRACTIONS * FALLBACK_SPEED; obstacles (S, M, K)."""
    target = SPEED_FRACTIONS * FALLBACK_SPEED
    s, v = np.full(len(target), s0), np.full(len(target), max(v0, 0.0))
    out = np.zeros((len(target), NUM_POSES + 1))
    out[:, 0] = s
    for t in range(1, NUM_POSES + 1):
        gap, idx = _lead(s_obj[t - 1], d_obj[t - 1], s)
        v_lead = np.where(idx >= 0, speeds[t - 1][np.maximum(idx, 0)] if speeds.shape[1] else 0.0, 0.0)
        end_gap = end - (s + EGO_FRONT_LENGTH)  # the end of the route stops the ego like a parked object
        v_lead = np.where(end_gap < gap, 0.0, v_lead)
        gap = np.maximum(np.minimum(gap, end_gap), 1e-3)
        s_star = MIN_GAP + v * HEADWAY + v * (v - v_lead) / (2 * np.sqrt(ACCEL_MAX * DECEL_MAX))
        accel = ACCEL_MAX * (1 - (v / target) ** IDM_DELTA - (np.maximum(s_star, 0.0) / gap) ** 2)
        v = np.maximum(v + np.clip(accel, -DECEL_MAX, ACCEL_MAX) * DT, 0.0)
        s = s + v * DT
        out[:, t] = s
    return out


def _crop(line: np.ndarray, position: np.ndarray) -> np.ndarray:
    """The stretch of the centerline from 10 m behind to CROP_AHEAD m ahead of the ego's foot point."""
    s0 = float(project_on_polyline(position[None], line)[0][0])
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=-1))])
    keep = (cum >= s0 - 10.0) & (cum <= s0 + CROP_AHEAD)
    lo, hi = max(np.argmax(keep) - 1, 0), min(len(line) - np.argmax(keep[::-1]) + 1, len(line))
    return line[lo:hi] if hi - lo >= 2 else line


def pdm_closed_reference(scenario: PDMScenario, score_fn: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    """(41, 11) simulated states of the best of the 15 IDM proposals according to ``score_fn``.

    Offset paths are parameterised by the arc length of the centerline and shifted along its normal."""
    line = _crop(scenario.centerline, scenario.ego[:2])
    centres, offsets, speeds = _obstacles(scenario, constant_velocity_tracks(scenario.tracks, NUM_POSES + 1))
    s_obj, d_obj = _path_coordinates(line, centres, offsets)  # (S, M, K)
    s0 = float(project_on_polyline(scenario.ego[None, :2], line)[0][0])
    end = float(np.linalg.norm(np.diff(line, axis=0), axis=-1).sum())
    speed0 = float(np.hypot(*scenario.ego[3:5]))
    progress = np.concatenate([_idm_progress(s_obj, d_obj - o, speeds, s0, speed0, end) for o in LATERAL_OFFSETS])
    offsets = np.repeat(LATERAL_OFFSETS, len(SPEED_FRACTIONS))[:, None]  # (15, 1)
    states = np.zeros((*progress.shape, STATE_DIM))
    states[..., :3] = interpolate_polyline(line, progress)
    states[..., 0] -= offsets * np.sin(states[..., 2])
    states[..., 1] += offsets * np.cos(states[..., 2])
    simulated = simulate(states, scenario.ego)
    return simulated[int(np.argmax(score_fn(simulated)))]
