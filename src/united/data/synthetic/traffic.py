"""Traffic participants: lane-following vehicles (IDM + signals), pedestrians, static objects."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from united.data.geometry import box_polygon_xy, wrap_angle
from united.data.schema import AGENT_CLASSES
from united.data.synthetic import polyline as pl
from united.data.synthetic.roads import RED, YELLOW, RoadNetwork

DT = 0.1  # simulator step (10 Hz)
LABEL = {name: i for i, name in enumerate(AGENT_CLASSES)}
# (length, width, height) means; spawn jitters them by a few percent.
SIZES = {"car": (4.6, 1.9, 1.6), "truck": (9.0, 2.5, 3.3), "bicycle": (1.8, 0.6, 1.7),
         "pedestrian": (0.6, 0.6, 1.75), "traffic_cone": (0.4, 0.4, 0.7), "barrier": (2.0, 0.4, 1.0)}


@dataclass(frozen=True)
class IDM:
    """Intelligent Driver Model parameters (Treiber et al. 2000)."""

    a_max: float = 1.5
    b_comfort: float = 2.0
    b_max: float = 6.0  # hard braking bound
    headway: float = 1.5
    min_gap: float = 2.5
    a_lat: float = 2.0  # comfortable lateral acceleration that sets curve speeds
    lookahead: float = 60.0

    def accel(self, v: float, v0: float, gap: float, dv: float) -> float:
        free = 1.0 - (v / max(v0, 0.1)) ** 4
        s_star = self.min_gap + max(0.0, v * self.headway + v * dv / (2 * np.sqrt(self.a_max * self.b_comfort)))
        interaction = (s_star / max(gap, 0.1)) ** 2 if np.isfinite(gap) else 0.0
        return float(np.clip(self.a_max * (free - interaction), -self.b_max, self.a_max))


@dataclass
class Obstacles:
    """Everything a driver must not hit, as BEV footprints now and predicted 1 s ahead."""

    ids: np.ndarray  # (N,) track ids (-1 = ego)
    centres: np.ndarray  # (N, 2)
    velocities: np.ndarray  # (N, 2) world
    points: np.ndarray  # (N, 8, 2) corners now and 1 s ahead (constant velocity)

    @classmethod
    def from_boxes(cls, ids: np.ndarray, boxes: np.ndarray, velocities: np.ndarray) -> "Obstacles":
        corners = box_polygon_xy(boxes) if len(boxes) else np.zeros((0, 4, 2))
        pts = np.concatenate([corners + velocities[:, None] * t for t in (0.0, 1.0)], 1)
        return cls(ids, boxes[:, :2].copy(), velocities, pts)


class LaneFollower:
    """A vehicle riding a sequence of lanes; ``s`` is the reference point's arc length on the path."""

    def __init__(self, network: RoadNetwork, lanes: list[int], s: float, v: float, v_des: float,
                 front: float, half_width: float, idm: IDM, rng: np.random.Generator | None = None) -> None:
        self.net, self.lanes, self.s, self.v, self.a = network, list(lanes), s, v, 0.0
        self.v_des, self.front, self.half_width, self.idm, self.rng = v_des, front, half_width, idm, rng
        self._rebuild()

    def _rebuild(self) -> None:
        self.points = pl.concat([self.net.lanes[i].points for i in self.lanes])
        self.s_cum = pl.cumulative_length(self.points)
        starts = np.cumsum([0.0] + [self.net.lanes[i].length for i in self.lanes])
        self.lane_starts = starts  # (K + 1,) path arc length where each lane begins
        self._pose_s = None
        self.curve_speed = np.sqrt(self.idm.a_lat / np.maximum(pl.curvature(self.points), 1e-4))

    def extend(self) -> bool:
        """Append random successors (agents only) until the lookahead fits; False at a dead end."""
        while self.rng is not None and self.s_cum[-1] - self.s < self.idm.lookahead + 10.0:
            options = self.net.lanes[self.lanes[-1]].successors
            if not options:
                break
            self.lanes.append(int(self.rng.choice(options)))
            self._rebuild()
        return self.s < self.s_cum[-1] - 0.5

    @property
    def pose(self) -> np.ndarray:
        """(3,) x, y, yaw; cached per arc length because every agent reads every other agent's pose."""
        if self._pose_s != self.s:
            self._pose, self._pose_s = pl.pose_at(self.points, self.s_cum, self.s), self.s
        return self._pose

    @property
    def lane_id(self) -> int:
        k = int(np.searchsorted(self.lane_starts, self.s, side="right") - 1)
        return self.lanes[min(k, len(self.lanes) - 1)]

    def _target_speed(self) -> float:
        """Lane speed capped by every curve ahead that cannot be reached at comfortable braking."""
        ahead = (self.s_cum > self.s) & (self.s_cum < self.s + self.idm.lookahead)
        reach = np.sqrt(self.curve_speed[ahead] ** 2 + 2 * self.idm.b_comfort * (self.s_cum[ahead] - self.s))
        return float(min(self.v_des, self.net.lanes[self.lane_id].speed_limit * 1.05, *reach, np.inf))

    def _signal_stop(self, t: float) -> float:
        """Arc length of the next stop line whose light is red (or yellow and stoppable); inf if none."""
        for k, lane_id in enumerate(self.lanes):
            start = self.lane_starts[k]
            if start < self.s or start > self.s + self.idm.lookahead:
                continue
            state = self.net.light_state(self.net.lanes[lane_id], t)
            stoppable = start - self.s - self.front > self.v ** 2 / (2 * self.idm.b_comfort)
            if state == RED or (state == YELLOW and stoppable):
                return start - 0.5
        return np.inf

    def _blocking(self, obstacles: Obstacles, own_id: int) -> tuple[float, float]:
        """(arc length, along-path speed) of the first obstacle point inside the swept corridor."""
        seg_keep = (self.s_cum[1:] > self.s) & (self.s_cum[:-1] < self.s + self.idm.lookahead)
        a, b = self.points[:-1][seg_keep], self.points[1:][seg_keep]
        # cheap pre-filter: obstacle centres within reach of a path vertex (boxes are < 10 m long)
        reach = (((obstacles.centres[:, None] - a[None]) ** 2).sum(-1)).min(1) < 12.0 ** 2
        near = np.flatnonzero(reach & (obstacles.ids != own_id))
        if not len(near):
            return np.inf, 0.0
        s0 = self.s_cum[:-1][seg_keep]
        pts = obstacles.points[near].reshape(-1, 2)  # (M, 2)
        d = b - a  # (S, 2)
        t = np.clip(np.einsum("msk,sk->ms", pts[:, None] - a[None], d) / np.maximum((d * d).sum(-1), 1e-9), 0, 1)
        dist = np.sqrt(((pts[:, None] - (a[None] + t[..., None] * d[None])) ** 2).sum(-1))  # (M, S)
        best = dist.argmin(1)
        rows = np.arange(len(pts))
        s_proj = s0[best] + t[rows, best] * np.linalg.norm(d[best], axis=1)
        hit = (dist[rows, best] < self.half_width + 0.5) & (s_proj > self.s)
        if not hit.any():
            return np.inf, 0.0
        m = int(np.flatnonzero(hit)[np.argmin(s_proj[hit])])
        obj = near[m // obstacles.points.shape[1]]
        yaw = self.pose[2]
        return float(s_proj[m]), float(obstacles.velocities[obj] @ np.array([np.cos(yaw), np.sin(yaw)]))

    def plan_accel(self, obstacles: Obstacles, own_id: int, t: float) -> float:
        s_obj, v_obj = self._blocking(obstacles, own_id)
        s_stop = self._signal_stop(t)
        gap, dv = (s_obj - self.s - self.front, self.v - v_obj) if s_obj < s_stop else (s_stop - self.s - self.front, self.v)
        return self.idm.accel(self.v, self._target_speed(), gap, dv)

    def advance(self, accel: float) -> None:
        v_new = max(0.0, self.v + accel * DT)
        self.a = (v_new - self.v) / DT
        self.s += 0.5 * (self.v + v_new) * DT
        self.v = v_new


@dataclass
class Vehicle:
    track_id: int
    label: int
    size: np.ndarray  # (3,) l, w, h
    driver: LaneFollower

    def box(self) -> np.ndarray:
        x, y, yaw = self.driver.pose
        return np.array([x, y, self.size[2] / 2, *self.size, yaw])

    def velocity(self) -> np.ndarray:
        yaw = self.driver.pose[2]
        return self.driver.v * np.array([np.cos(yaw), np.sin(yaw)])


@dataclass
class Pedestrian:
    """Walks a polyline end to end and back; at a crossing (``gated``) it waits for a gap in traffic."""

    track_id: int
    size: np.ndarray
    path: np.ndarray  # (P, 2)
    speed: float
    s: float = 0.0
    direction: int = 1
    wait: float = 0.0
    gated: bool = False
    moving: bool = field(default=False, init=False)

    def __post_init__(self) -> None:
        self.s_cum = pl.cumulative_length(self.path)

    label = LABEL["pedestrian"]

    def box(self) -> np.ndarray:
        x, y, yaw = pl.pose_at(self.path, self.s_cum, self.s)
        yaw = yaw if self.direction > 0 else yaw + np.pi
        return np.array([x, y, self.size[2] / 2, *self.size, float(wrap_angle(yaw))])

    def velocity(self) -> np.ndarray:
        if not self.moving:
            return np.zeros(2)
        yaw = self.box()[6]
        return self.speed * np.array([np.cos(yaw), np.sin(yaw)])

    def step(self, traffic_clear: bool) -> None:
        if not self.moving:
            self.wait -= DT
            self.moving = self.wait <= 0 and (traffic_clear or not self.gated)
            return
        self.s += self.direction * self.speed * DT
        if not 0.0 <= self.s <= self.s_cum[-1]:
            self.s = float(np.clip(self.s, 0.0, self.s_cum[-1]))
            self.direction, self.moving, self.wait = -self.direction, False, 3.0


@dataclass
class StaticObject:
    track_id: int
    label: int
    box_world: np.ndarray  # (7,)

    def box(self) -> np.ndarray:
        return self.box_world

    def velocity(self) -> np.ndarray:
        return np.zeros(2)


def crossing_clear(walk: np.ndarray, vehicles: Obstacles) -> bool:
    """No moving vehicle approaching a crossing closer than ~4 s of travel (pedestrian gap acceptance)."""
    centre = walk.mean(0)
    rel = centre - vehicles.centres
    dist = np.linalg.norm(rel, axis=1)
    speed = np.linalg.norm(vehicles.velocities, axis=1)
    approaching = (rel * vehicles.velocities).sum(1) > 0
    return not np.any((speed > 0.5) & approaching & (dist < np.maximum(10.0, 4.0 * speed)))
