"""PDM-Closed reference as navsim v1.1 builds it for the metric cache (pdm_planner/: abstract_pdm_closed_planner.py,
proposal/pdm_generator.py, proposal/batch_idm_policy.py, observation/pdm_observation.py, utils/pdm_path.py).

Paths: the route centerline and its copies shifted by -1 m and +1 m along each point's normal, in that order.
Per path, five IDM policies (0.2 .. 1.0 of the starting lane's speed limit, 15 m/s without one) are unrolled at
10 Hz against a constant-velocity forecast of the objects present now and the red on-route connectors (as
obstacles). The 15 proposals are simulated and scored (v1) against that forecast; the best proposal's IDM poses
(not its simulation) are the reference that the scorer simulates next to the agent."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import shapely
import shapely.ops

from ...data.schema import AGENT_CLASSES
from .common import DT, EGO_LENGTH, EGO_WIDTH, NUM_POSES, STATE_DIM
from .geometry import box_coords, ego_coords
from .scenario import PDMScenario, Tracks

SPEED_FRACTIONS = np.array([0.2, 0.4, 0.6, 0.8, 1.0])
LATERAL_OFFSETS = (0.0, -1.0, 1.0)  # the centerline first, then the lateral_offsets [-1, 1] of the cache
FALLBACK_SPEED = 15.0  # m/s
MIN_GAP, HEADWAY, ACCEL_MAX, DECEL_MAX = 1.0, 1.5, 1.5, 3.0  # m, s, m/s^2, m/s^2
IDM_EXPONENT = 10  # BatchIDMPolicy.propagate's acceleration exponent
LEAD_UPDATE = 2  # PDMGenerator leading_agent_update_rate: the lead is re-selected at even steps only
TRAJECTORY_POSES = 50  # the cache's future sampling (5 s) sets the corridor length
OBSERVATION_RES = 2  # PDMObservation.observation_sample_res of the planner: the forecast moves every 0.2 s
MAP_RADIUS = 100.0  # m, objects farther from the ego centre are not observed
FORECAST_STEPS = 52  # observation indices 0 .. 51 (50 samples + resolution)
# pdm_object_manager.py MAX_STATIC_OBJECTS / MAX_DYNAMIC_OBJECTS (nuPlan VEHICLE, PEDESTRIAN, BICYCLE), in the order
# get_nearest_objects returns them
OBJECT_CAPS = {"static": 50, "vehicle": 50, "pedestrian": 25, "bicycle": 10}
_GROUP_OF_LABEL = np.array(
    [
        {"pedestrian": "pedestrian", "bicycle": "bicycle", "motorcycle": "bicycle"}.get(c, "vehicle")
        for c in AGENT_CLASSES
    ]
    + ["vehicle"]
)  # the last entry: label -1 (unknown) counts as a vehicle


@dataclass
class Forecast:
    """Objects of PDMObservation.update: polygons (S, M) at 0.1 s steps, held for OBSERVATION_RES steps."""

    tokens: list[str]
    polygons: np.ndarray  # (S, M) shapely polygons
    boxes: Tracks  # the forecast tracks (red lights excluded), for the scorer
    velocity: np.ndarray  # (M,) speed at t=0: |v| (agents), 0 (static objects, red lights)
    heading: np.ndarray  # (M,) heading at t=0
    is_agent: np.ndarray  # (M,) dynamic agents (their velocity projects onto the ego heading)
    is_red: np.ndarray  # (M,)
    collided: np.ndarray  # (M,) overlapping the ego at t=0 (red lights: only when the ego lies within)


def observed_objects(tracks: Tracks) -> np.ndarray:
    """Indices of the objects PDMObservation keeps at t=0, in its order: within MAP_RADIUS of the ego centre, the
    nearest OBJECT_CAPS[group] of each group (PDMObjectManager.get_nearest_objects), static objects first."""
    now = np.flatnonzero(np.isfinite(tracks.boxes[0, :, 0]))
    centre = ego_coords(np.zeros(STATE_DIM))[4]
    dist = np.hypot(*(tracks.boxes[0, now, :2] - centre).T)
    now, dist = now[dist <= MAP_RADIUS], dist[dist <= MAP_RADIUS]
    labels = np.full(len(tracks.tokens), -1) if tracks.labels is None else tracks.labels
    group = np.where(tracks.is_agent[now], _GROUP_OF_LABEL[labels[now]], "static")
    return np.concatenate(
        [now[group == g][np.argsort(dist[group == g])][:cap] for g, cap in OBJECT_CAPS.items()]
    ).astype(np.int64)


def forecast(scenario: PDMScenario) -> Forecast:
    """Constant-velocity forecast of the objects present now (PDMObservation.update with PDMObjectManager)."""
    tr = scenario.tracks
    keep = observed_objects(tr)
    x, y, yaw, length, width = tr.boxes[0, keep].T
    speed, is_agent = tr.speed[0, keep], tr.is_agent[keep]
    reversing = np.zeros(len(keep), bool) if tr.reversing is None else tr.reversing[keep]
    heading = np.where(reversing, yaw + np.pi, yaw)  # the forecast moves along the velocity's side of the heading
    t = (np.arange(FORECAST_STEPS) // OBSERVATION_RES * OBSERVATION_RES) * DT  # (S,)
    move = np.where(is_agent, speed, 0.0)[None] * t[:, None]
    xs, ys = x[None] + move * np.cos(heading)[None], y[None] + move * np.sin(heading)[None]
    boxes = np.stack(
        [xs, ys, np.broadcast_to(yaw, xs.shape), np.broadcast_to(length, xs.shape), np.broadcast_to(width, xs.shape)],
        -1,
    )
    polygons = shapely.polygons(box_coords(*np.moveaxis(boxes, -1, 0)))  # (S, M)
    tokens = [tr.tokens[k] for k in keep]
    red = [p for p, on in zip(scenario.red_lights, scenario.red_light_active[0]) if on]
    red_polys = np.array([shapely.Polygon(p) for p in red], dtype=object)
    ego = shapely.Polygon(ego_coords(np.zeros(STATE_DIM))[:4])
    collided = np.concatenate(
        [shapely.intersects(polygons[0], ego), np.array([ego.within(p) for p in red_polys], bool)]
    )
    all_polys = np.concatenate([polygons, np.broadcast_to(red_polys, (FORECAST_STEPS, len(red)))], 1)
    n_red = len(red)
    forecast_tracks = Tracks(
        tokens, boxes, np.broadcast_to(np.where(is_agent, speed, 0.0), xs.shape).copy(), is_agent.copy()
    )
    return Forecast(
        tokens + [f"red_light_{k}" for k in range(n_red)],
        all_polys,
        forecast_tracks,
        np.concatenate([np.where(is_agent, speed, 0.0), np.zeros(n_red)]),
        np.concatenate([yaw, np.zeros(n_red)]),
        np.concatenate([is_agent, np.zeros(n_red, bool)]),
        np.concatenate([np.zeros(len(tokens), bool), np.ones(n_red, bool)]),
        collided,
    )


class Path:
    """PDMPath: linear interpolation of (x, y, unwrapped heading) over the arc length of a discrete path."""

    def __init__(self, poses: np.ndarray):
        self.poses = poses.copy()
        self.poses[:, 2] = np.unwrap(poses[:, 2])
        self.progress = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(poses[:, :2], axis=0).T))])
        self.length = float(self.progress[-1])
        self.line = shapely.LineString(poses[:, :2])

    def interpolate(self, s: np.ndarray) -> np.ndarray:
        s = np.clip(s, 1e-5, self.length)
        out = np.stack([np.interp(s, self.progress, self.poses[:, c]) for c in range(3)], -1)
        out[..., 2] = np.angle(np.exp(1j * out[..., 2]))
        return out

    def substring(self, start: float, end: float) -> shapely.LineString:
        start, end = np.clip([start, end], 0.0, self.length)
        inside = (start <= self.progress) & (self.progress <= end)
        if inside.sum() > 1:
            return shapely.LineString(self.poses[inside, :2])
        return shapely.ops.substring(self.line, start, end)

    def offset(self, d: float) -> Path:
        """parallel_discrete_path: every point moved by ``d`` along its left normal."""
        h = self.poses[:, 2]
        return Path(np.stack([self.poses[:, 0] - d * np.sin(h), self.poses[:, 1] + d * np.cos(h), h], -1))


def centerline_poses(line: np.ndarray) -> np.ndarray:
    """(P, 2) points -> (P, 3) with each point's heading that of the segment it starts (the last repeats)."""
    keep = np.r_[True, np.hypot(*np.diff(line, axis=0).T) > 1e-9]  # a repeated joint has no heading
    line = line[keep]
    d = np.diff(line, axis=0)
    heading = np.arctan2(d[:, 1], d[:, 0])
    return np.concatenate([line, np.append(heading, heading[-1])[:, None]], 1)


def _ego_polygons(poses: np.ndarray) -> np.ndarray:
    """(F, 3) rear-axle poses -> (F,) footprints."""
    states = np.zeros((len(poses), STATE_DIM))
    states[:, :3] = poses
    return shapely.polygons(ego_coords(states)[:, :4])


def _unroll(path: Path, fc: Forecast, v0: float, targets: np.ndarray) -> np.ndarray:
    """(F, 41, 3) IDM poses of one path (PDMGenerator.generate_proposals for one lateral batch)."""
    n = len(targets)
    s0 = float(path.line.project(shapely.Point(0.0, 0.0)))
    progress, velocity = np.full(n, s0), np.full(n, v0)
    poses = np.zeros((n, NUM_POSES + 1, 3))
    poses[:, 0] = path.interpolate(np.array([s0]))[0]
    corridor = path.substring(s0, s0 + abs(targets.max()) * TRAJECTORY_POSES * DT).buffer(
        EGO_WIDTH / 2, cap_style="square"
    )
    lead = np.zeros((n, 3))  # progress, velocity, rear length; zero before the first selection (navsim)
    for t in range(1, NUM_POSES + 1):
        if t % LEAD_UPDATE == 0:
            lead = _select_leads(path, fc, corridor, t, progress, poses[:, t - 1], lead)
        closing = velocity * (velocity - lead[:, 1]) / (2 * np.sqrt(ACCEL_MAX * DECEL_MAX))
        s_star = MIN_GAP + velocity * HEADWAY + closing
        gap = np.maximum(lead[:, 0] - progress - lead[:, 2], MIN_GAP)
        accel = ACCEL_MAX * (1 - (velocity / targets) ** IDM_EXPONENT - (s_star / gap) ** 2)
        progress, velocity = progress + DT * velocity, velocity + DT * np.clip(accel, -DECEL_MAX, ACCEL_MAX)
        poses[:, t] = path.interpolate(progress)
    return poses


def _select_leads(
    path: Path, fc: Forecast, corridor, t: int, progress: np.ndarray, poses: np.ndarray, previous: np.ndarray
) -> np.ndarray:
    """PDMGenerator._update_leading_agents. One row buffer is shared by the proposals of a path, so a value not
    written for a proposal (the velocity when driving free or behind a red light, the rear length behind an
    object) carries over from the proposal before it, as in navsim."""
    polys = fc.polygons[t]
    hits = np.flatnonzero(shapely.intersects(polys, corridor) & ~fc.collided)
    obj_progress = shapely.line_locate_point(path.line, shapely.centroid(polys[hits])) if len(hits) else np.zeros(0)
    row = np.zeros(3)
    out = previous.copy()
    ego = _ego_polygons(poses) if len(hits) else None
    for p in range(len(progress)):
        ahead = hits[obj_progress > progress[p]]
        if len(ahead):
            dist = shapely.distance(ego[p], polys[ahead])
            j = ahead[int(np.argmin(dist))]
            row[0] = progress[p] + dist.min()
            if not fc.is_red[j]:
                row[1] = fc.velocity[j] * np.cos(fc.heading[j] - poses[p, 2]) if fc.is_agent[j] else 0.0
        else:
            row[0], row[2] = path.length, EGO_LENGTH / 2
        out[p] = row
    return out


def pdm_closed_proposals(scenario: PDMScenario) -> tuple[np.ndarray, Forecast, Path]:
    """(15, 41, 11) IDM proposals (x, y, heading set), the forecast and the centerline path."""
    centre = Path(centerline_poses(np.asarray(scenario.centerline, np.float64)))
    limit = scenario.speed_limit if np.isfinite(scenario.speed_limit) else FALLBACK_SPEED
    targets = SPEED_FRACTIONS * limit
    fc = forecast(scenario)
    v0 = float(scenario.ego[3])  # rear-axle longitudinal velocity
    poses = np.concatenate(
        [_unroll(centre if d == 0.0 else centre.offset(d), fc, v0, targets) for d in LATERAL_OFFSETS]
    )
    states = np.zeros((*poses.shape[:2], STATE_DIM))
    states[..., :3] = poses
    return states, fc, centre


def pdm_closed_reference(scenario: PDMScenario, score_fn: Callable[[np.ndarray, Forecast], np.ndarray]) -> np.ndarray:
    """(41, 11) IDM states of the proposal that ``score_fn`` (simulate + score against the forecast) ranks first."""
    proposals, fc, _ = pdm_closed_proposals(scenario)
    return proposals[int(np.argmax(score_fn(proposals, fc)))]


__all__ = ["Forecast", "forecast", "pdm_closed_proposals", "pdm_closed_reference"]
