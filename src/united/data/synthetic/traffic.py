"""Traffic participants: a vectorised fleet of lane-following vehicles (IDM + signals), pedestrians, statics.

Every vehicle path is resampled to a 1 m grid and lightly smoothed, so that one step of the whole fleet
(pose lookup, curve speeds, signals, the corridor / lead-vehicle check, IDM) is a handful of array operations.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from united.data.geometry import box_polygon_xy, wrap_angle
from united.data.schema import AGENT_CLASSES
from united.data.synthetic import polyline as pl
from united.data.synthetic.roads import RED, YELLOW, RoadNetwork

DT = 0.1  # simulator step (10 Hz)
SMOOTH = 7  # moving-average window (1 m grid points) that rounds straight/arc kinks (bounded yaw acceleration)
AXIS_POINTS = 9  # obstacle points along a footprint's long axis (plus its 4 corners)
CORRIDOR_STEP = 2  # grid points per corridor segment (2 m chords: < 5 cm off a 10 m radius arc)
LABEL = {name: i for i, name in enumerate(AGENT_CLASSES)}
# (length, width, height) means; spawn jitters them by a few percent.
SIZES = {
    "car": (4.6, 1.9, 1.6),
    "truck": (9.0, 2.5, 3.3),
    "bicycle": (1.8, 0.6, 1.7),
    "pedestrian": (0.6, 0.6, 1.75),
    "traffic_cone": (0.4, 0.4, 0.7),
    "barrier": (2.0, 0.4, 1.0),
}


@dataclass(frozen=True)
class IDM:
    """Intelligent Driver Model (Treiber et al. 2000) plus the comfort limits of the logged expert.

    NAVSIM's comfort bounds are 4.05 m/s^2 deceleration and 4.13 m/s^3 jerk; IDM brakes at about
    b_kin^2 / b for a kinematic need b_kin, so signals needing more than ``b_commit`` are passed (dilemma zone)."""

    a_max: float = 1.5
    b_comfort: float = 2.5
    b_max: float = 6.0  # emergency bound
    b_commit: float = 2.0
    jerk: float = 2.5  # |da/dt| limit unless braking harder than ``b_emergency`` (margin for 4.13)
    b_emergency: float = 4.5
    stop_tau: float = 1.0  # (s) braking fades as v / stop_tau near standstill: no jerk when the wheels stop
    headway: float = 1.5
    min_gap: float = 2.5
    stop_gap: float = 1.0  # front bumper to stop line when waiting
    b_start: float = 0.5  # kinematic braking starts once meeting a target needs this deceleration
    a_lat: float = 1.6  # lateral acceleration that sets curve speeds (IDM overshoots them a little: logged <= 2.5)
    lookahead: float = 80.0

    def accel(
        self, v: np.ndarray, v0: np.ndarray, gap: np.ndarray, dv: np.ndarray, headway: float, min_gap: float
    ) -> np.ndarray:
        """Vectorised IDM; the free-road term is floored at -b_comfort so a slower target is met gently."""
        floor = -self.b_comfort / self.a_max
        free = np.where(v0 > 0.1, np.maximum(1.0 - (v / np.maximum(v0, 0.1)) ** 4, floor), floor)
        s_star = min_gap + np.maximum(0.0, v * headway + v * dv / (2 * np.sqrt(self.a_max * self.b_comfort)))
        interaction = np.where(np.isfinite(gap), (s_star / np.maximum(gap, 0.1)) ** 2, 0.0)
        return np.clip(self.a_max * (free - interaction), -self.b_max, self.a_max)


def _need(v: np.ndarray, v_target: np.ndarray | float, distance: np.ndarray) -> np.ndarray:
    """Constant deceleration that slows from ``v`` to ``v_target`` within ``distance`` (0 if not faster)."""
    return np.where(v > v_target, (v**2 - v_target**2) / (2 * np.maximum(distance, 0.1)), 0.0)


def _moving_average(x: np.ndarray, k: int) -> np.ndarray:
    pad = np.concatenate([np.repeat(x[:1], k // 2, 0), x, np.repeat(x[-1:], k // 2, 0)])
    c = np.cumsum(np.concatenate([np.zeros((1,) + x.shape[1:]), pad]), 0)
    return (c[k:] - c[:-k]) / k


@dataclass
class Path:
    """A lane sequence on a 1 m grid: grid point k lies at arc length k of the concatenated centrelines."""

    lanes: list[int]
    xy: np.ndarray  # (L, 2)
    yaw: np.ndarray  # (L,) unwrapped
    v_curve: np.ndarray  # (L,) sqrt(a_lat / curvature)
    v_limit: np.ndarray  # (L,) speed limit of the lane under each grid point
    signal_s: np.ndarray  # (K,) arc length where each signalled connector begins (its stop line)
    signal_light: np.ndarray  # (K,) index into RoadNetwork light keys

    @classmethod
    def build(cls, net: RoadNetwork, lanes: list[int], a_lat: float, lights: dict) -> Path:
        points = pl.concat([net.lanes[i].points for i in lanes])
        s = pl.cumulative_length(points)
        grid = np.arange(0.0, s[-1] + 1e-9, 1.0)
        xy = (
            _moving_average(pl.pose_at(points, s, grid)[:, :2], SMOOTH)
            if len(grid) > SMOOTH
            else pl.pose_at(points, s, grid)[:, :2]
        )
        d = np.gradient(xy, axis=0) if len(xy) > 1 else np.array([[1.0, 0.0]])
        yaw = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
        kappa = np.abs(np.gradient(yaw)) if len(yaw) > 1 else np.zeros(1)
        starts = np.cumsum([0.0] + [net.lanes[i].length for i in lanes])[:-1]
        under = np.clip(np.searchsorted(starts, np.arange(len(xy)), side="right") - 1, 0, len(lanes) - 1)
        v_limit = np.array([net.lanes[i].speed_limit for i in lanes])[under]
        signalled = [k for k, i in enumerate(lanes) if net.lanes[i].light is not None]
        return cls(
            list(lanes),
            xy,
            yaw,
            np.sqrt(a_lat / np.maximum(kappa, 1e-4)),
            v_limit,
            starts[signalled],
            np.array([lights[net.lanes[lanes[k]].light] for k in signalled], np.int64),
        )

    @property
    def length(self) -> float:
        return float(len(self.xy) - 1)


class Fleet:
    """N lane-following drivers stepped together. Row i rides ``paths[i]``; ``s[i]`` is its reference point's
    arc length there (rear axle for the ego, box centre for agents); ``front`` is reference -> front bumper.
    A driver's speed is capped by its own ``v_des``, by ``limit_share`` times each lane's speed limit and by the
    curves, each met ahead at comfortable braking."""

    def __init__(self, net: RoadNetwork, idm: IDM, rng: np.random.Generator | None = None) -> None:
        self.net, self.idm, self.rng = net, idm, rng
        self.lights = {key: n for n, key in enumerate(net.light_keys())}
        self.paths: list[Path] = []
        self.s, self.v, self.a, self.v_des, self.limit_share = (np.zeros(0) for _ in range(5))
        self.committed = np.zeros(0)  # arc length of the stop line a driver has committed to pass (-inf: none)
        self.front, self.half_width = np.zeros(0), np.zeros(0)
        self.track_ids, self.labels, self.sizes = np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3))
        self.extendable = np.zeros(0, bool)  # False: a fixed path (the ego route) that is never extended or dropped
        self._packed: tuple | None = None
        self._pose_cache: tuple | None = None

    def __len__(self) -> int:
        return len(self.paths)

    def add(
        self,
        lanes: list[int],
        s: float,
        v: float,
        v_des: float,
        size: np.ndarray,
        track_id: int,
        label: int,
        front: float | None = None,
        extendable: bool = True,
        limit_share: float = 1.0,
    ) -> None:
        self.paths.append(Path.build(self.net, lanes, self.idm.a_lat, self.lights))
        row = dict(
            s=s,
            v=v,
            a=0.0,
            committed=-np.inf,
            v_des=v_des,
            limit_share=limit_share,
            front=size[0] / 2 if front is None else front,
            half_width=size[1] / 2,
            track_ids=track_id,
            labels=label,
            extendable=extendable,
        )
        for name, value in row.items():
            setattr(self, name, np.append(getattr(self, name), value).astype(getattr(self, name).dtype))
        self.sizes = np.concatenate([self.sizes, np.asarray(size, np.float64)[None]])
        self._packed = self._pose_cache = None

    def keep(self, mask: np.ndarray) -> None:
        if mask.all():
            return
        self.paths = [p for p, k in zip(self.paths, mask) if k]
        for name in (
            "s",
            "v",
            "a",
            "committed",
            "v_des",
            "limit_share",
            "front",
            "half_width",
            "track_ids",
            "labels",
            "sizes",
            "extendable",
        ):
            setattr(self, name, getattr(self, name)[mask])
        self._packed = self._pose_cache = None

    def extend(self) -> np.ndarray:
        """Append random successors until the lookahead fits; (N,) False where an extendable path dead-ends."""
        need = self.idm.lookahead + 10.0
        for i in np.flatnonzero((self._pack()[3] - self.s < need) & self.extendable):
            lanes = list(self.paths[i].lanes)
            while (
                self.rng is not None
                and self.net.lanes[lanes[-1]].successors
                and sum(self.net.lanes[k].length for k in lanes) - self.s[i] < need
            ):
                lanes.append(int(self.rng.choice(self.net.lanes[lanes[-1]].successors)))
            if len(lanes) > len(self.paths[i].lanes):
                self.paths[i] = Path.build(self.net, lanes, self.idm.a_lat, self.lights)
                self._packed = self._pose_cache = None
        return (self.s < self._pack()[3] - 0.5) | ~self.extendable

    # ---------------------------------------------------------------- packed views
    def _pack(self) -> tuple:
        """Paths padded to (N, L) arrays (last point repeated), their speed caps (curves and each driver's share of
        the speed limits), lengths and signal tables (N, K)."""
        if self._packed is None:
            n, size = len(self.paths), max([len(p.xy) for p in self.paths], default=1)
            k = max([len(p.signal_s) for p in self.paths], default=0)
            xy, yaw, v_cap = np.zeros((n, size, 2)), np.zeros((n, size)), np.full((n, size), np.inf)
            sig_s, sig_light = np.full((n, max(k, 1)), np.inf), np.zeros((n, max(k, 1)), np.int64)
            for i, p in enumerate(self.paths):
                m = len(p.xy)
                xy[i, :m], xy[i, m:] = p.xy, p.xy[-1]
                yaw[i, :m], yaw[i, m:] = p.yaw, p.yaw[-1]
                v_cap[i, :m] = np.minimum(p.v_curve, self.limit_share[i] * p.v_limit)
                sig_s[i, : len(p.signal_s)], sig_light[i, : len(p.signal_s)] = p.signal_s, p.signal_light
            self._packed = (xy, yaw, v_cap, np.array([p.length for p in self.paths]), sig_s, sig_light)
        return self._packed

    def poses(self, ahead: np.ndarray | float = 0.0) -> np.ndarray:
        """(N, 3) x, y, yaw at ``s + ahead`` (linear interpolation on the grid); cached for ahead = 0."""
        if not len(self):
            return np.zeros((0, 3))
        xy, yaw, _, length, _, _ = self._pack()
        now = np.isscalar(ahead) and ahead == 0.0
        if now and self._pose_cache is not None and np.array_equal(self._pose_cache[0], self.s):
            return self._pose_cache[1]
        s = np.clip(self.s + ahead, 0.0, length)
        k = np.minimum(s.astype(np.int64), xy.shape[1] - 2) if xy.shape[1] > 1 else np.zeros(len(s), np.int64)
        t = (s - k)[:, None]
        rows = np.arange(len(s))
        k1 = np.minimum(k + 1, xy.shape[1] - 1)
        p = xy[rows, k] * (1 - t) + xy[rows, k1] * t
        h = yaw[rows, k] * (1 - t[:, 0]) + yaw[rows, k1] * t[:, 0]
        pose = np.concatenate([p, wrap_angle(h)[:, None]], 1)
        if now:
            self._pose_cache = (self.s.copy(), pose)
        return pose

    def boxes(self, ahead: float = 0.0) -> np.ndarray:
        """(N, 7) agent boxes centred on the reference point (ahead: predicted along the path, in seconds)."""
        pose = self.poses(self.v * ahead)
        return np.concatenate([pose[:, :2], self.sizes[:, 2:3] / 2, self.sizes, pose[:, 2:3]], 1)

    def velocities(self) -> np.ndarray:
        yaw = self.poses()[:, 2]
        return self.v[:, None] * np.stack([np.cos(yaw), np.sin(yaw)], 1)

    # ---------------------------------------------------------------- control
    def curve_limits(self) -> tuple[np.ndarray, np.ndarray]:
        """(N,) target speed (desired speed capped by every curve and speed limit ahead reachable at comfortable
        braking) and (N,) the constant deceleration that meets the tightest of them ahead exactly (0 if none binds)."""
        v_cap = self._pack()[2]
        ahead = np.arange(int(self.idm.lookahead) + 1)
        k = np.minimum(self.s.astype(np.int64)[:, None] + ahead, v_cap.shape[1] - 1)
        vc2 = np.take_along_axis(v_cap, k, 1) ** 2  # (N, A)
        reach = np.sqrt(vc2 + 2 * self.idm.b_comfort * ahead)
        need = (self.v[:, None] ** 2 - vc2) / (2 * np.maximum(ahead, 1.0))
        return np.minimum(self.v_des, reach.min(1)), np.maximum(need.max(1), 0.0)

    def _signal_gap(self, t: float, sig_s: np.ndarray, sig_light: np.ndarray) -> np.ndarray:
        """(N,) front bumper -> the nearest stop line ahead whose light is red or yellow.

        A driver who meets a yellow it cannot stop for within ``b_commit`` commits to passing that line (kept in
        ``committed`` so the red that follows does not make it brake hard); a red is obeyed whenever physically
        possible (``b_max``), e.g. by agents spawned close to a red line."""
        states = np.array([self.net.arm_state(j, arm, t) for j, arm in self.lights] or [0])[sig_light]
        gap = sig_s - self.s[:, None] - self.front[:, None]
        need = self.v[:, None] ** 2 / (2 * np.maximum(gap, 0.5))  # deceleration that stops at the line
        upcoming = (gap > 0) & (gap < self.idm.lookahead) & (sig_s != self.committed[:, None])
        commit = upcoming & (states == YELLOW) & (need > self.idm.b_commit)
        self.committed = np.where(commit.any(1), np.where(commit, sig_s, -np.inf).max(1), self.committed)
        stop = (
            upcoming
            & (sig_s != self.committed[:, None])
            & (((states == YELLOW) & (need <= self.idm.b_commit)) | ((states == RED) & (need <= self.idm.b_max)))
        )
        return np.where(stop, gap, np.inf).min(1)

    def plan_accel(self, obstacles: Obstacles, t: float) -> np.ndarray:
        """(N,) acceleration: the min of IDM behind the lead obstacle, IDM towards a stop line and kinematic
        braking; then faded near standstill and jerk-limited (except emergencies)."""
        if not len(self):
            return np.zeros(0)
        xy, _, _, length, sig_s, sig_light = self._pack()
        v0, b_curve = self.curve_limits()
        s_obj, v_obj = self._blocking(obstacles, xy, length)
        idm = self.idm
        gap_lead, gap_stop = s_obj - self.s - self.front, self._signal_gap(t, sig_s, sig_light)
        a_lead = idm.accel(self.v, v0, gap_lead, self.v - v_obj, idm.headway, idm.min_gap)
        a_stop = idm.accel(self.v, v0, gap_stop, self.v, 0.0, idm.stop_gap)
        # IDM alone brakes late and then hard for standing targets: also brake at the constant deceleration
        # that meets each target (a curve, a stop line, the lead's speed behind it) once it exceeds b_start
        need = np.maximum.reduce(
            [
                b_curve,
                _need(self.v, 0.0, gap_stop - idm.stop_gap),
                _need(self.v, np.maximum(v_obj, 0.0), gap_lead - idm.min_gap),
            ]
        )
        a_kinematic = np.where(need > idm.b_start, -1.05 * need, np.inf)
        a = np.minimum.reduce([a_lead, a_stop, a_kinematic])
        limited = np.clip(np.maximum(a, -0.3 - self.v / idm.stop_tau), self.a - idm.jerk * DT, self.a + idm.jerk * DT)
        return np.maximum(np.where(a < -idm.b_emergency, a, limited), -idm.b_max)

    def _blocking(self, obstacles: Obstacles, xy: np.ndarray, length: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N,) arc length and along-path speed of the first obstacle point inside each swept corridor.

        Three stages keep it cheap: obstacle centres within reach of the vehicle, then within reach of its
        path samples, then exact point-to-segment distances for the few (vehicle, footprint) pairs left."""
        n, idm = len(self), self.idm
        j = np.arange(0, int(idm.lookahead) + 1, CORRIDOR_STEP)
        k = np.minimum(self.s.astype(np.int64)[:, None] + j, xy.shape[1] - 1)  # (N, J)
        rows = np.arange(n)[:, None]
        sx, sy = xy[rows, k, 0], xy[rows, k, 1]  # (N, J) path samples
        pos = self.poses()
        c, r = obstacles.centres, obstacles.radius  # (E, 2), (E,)
        d2 = (pos[:, :1] - c[None, :, 0]) ** 2 + (pos[:, 1:2] - c[None, :, 1]) ** 2  # (N, E)
        near = (d2 < (idm.lookahead + r[None] + 2.0) ** 2) & (
            self.track_ids[:, None] != obstacles.ids[obstacles.owner][None]
        )
        qi, qe = np.nonzero(near)
        # a point on a 2 m chord is within 1 m of one of its end samples
        reach = self.half_width[qi] + 0.5 + 0.5 * CORRIDOR_STEP + r[qe]
        close = ((sx[qi] - c[qe, :1]) ** 2 + (sy[qi] - c[qe, 1:]) ** 2).min(1) < reach**2
        qi, qe = qi[close], qe[close]
        s_hit, v_along = np.full(n, np.inf), np.zeros(n)
        if not len(qi):
            return s_hit, v_along
        ax, ay = sx[qi, None, :-1], sy[qi, None, :-1]  # (Q, 1, J-1) segment starts
        dx, dy = np.diff(sx[qi], axis=1)[:, None], np.diff(sy[qi], axis=1)[:, None]
        px, py = obstacles.points[qe, :, :1], obstacles.points[qe, :, 1:]  # (Q, K, 1)
        tt = np.clip(((px - ax) * dx + (py - ay) * dy) / np.maximum(dx * dx + dy * dy, 1e-9), 0.0, 1.0)
        dist2 = (px - ax - tt * dx) ** 2 + (py - ay - tt * dy) ** 2  # (Q, K, J-1)
        dist2 = np.where((k[qi, None, :-1] < length[qi, None, None]), dist2, np.inf)
        q = np.arange(len(qi))[:, None]
        best = dist2.argmin(-1)  # (Q, K) nearest segment per point
        s_proj = k[qi[:, None], best] + tt[q, np.arange(tt.shape[1])[None], best] * CORRIDOR_STEP
        near_seg = dist2[q, np.arange(tt.shape[1])[None], best] < (self.half_width[qi, None] + 0.5) ** 2
        ahead = s_proj > (self.s + self.front - 1.0)[qi, None]  # alongside: braking would not help
        masked = np.where(near_seg & ahead, s_proj, np.inf)
        point = masked.argmin(1)
        s_pair, seg_index = masked[q[:, 0], point], best[q[:, 0], point]  # (Q,) nearest hit per pair, its segment
        order = np.lexsort((s_pair, qi))
        first = order[np.unique(qi[order], return_index=True)[1]]
        hit_rows = qi[first]
        s_hit[hit_rows] = s_pair[first]
        heading = np.stack([dx[first, 0, seg_index[first]], dy[first, 0, seg_index[first]]], -1)  # (R, 2)
        heading /= np.maximum(np.linalg.norm(heading, axis=-1, keepdims=True), 1e-9)
        v_along[hit_rows] = (obstacles.velocities[obstacles.owner[qe[first]]] * heading).sum(-1)
        return s_hit, v_along

    def advance(self, accel: np.ndarray) -> None:
        v_new = np.maximum(0.0, self.v + accel * DT)
        self.a = (v_new - self.v) / DT
        self.s = self.s + 0.5 * (self.v + v_new) * DT
        self.v = v_new


@dataclass
class Obstacles:
    """Everything a driver must not hit: BEV footprints now and predicted 1 s ahead, as outline points."""

    ids: np.ndarray  # (N,) track ids (-1 = ego)
    velocities: np.ndarray  # (N, 2) world
    points: np.ndarray  # (E = 2N, 4 + AXIS_POINTS, 2) corners and long-axis points of each footprint
    centres: np.ndarray  # (E, 2)
    radius: np.ndarray  # (E,) half diagonals
    owner: np.ndarray  # (E,) row in ids / velocities

    @classmethod
    def from_boxes(
        cls, ids: np.ndarray, boxes: np.ndarray, boxes_ahead: np.ndarray, velocities: np.ndarray
    ) -> Obstacles:
        both = np.concatenate([boxes, boxes_ahead])
        corners = box_polygon_xy(both) if len(both) else np.zeros((0, 4, 2))
        centres = both[:, :2]
        # points along the long axis too, < 3 m apart on a 20 m claim: nothing long slips through a corridor
        along = np.linspace(-0.5, 0.5, AXIS_POINTS)[None, :, None] * both[:, None, 3:4]
        axis = centres[:, None] + along * np.stack([np.cos(both[:, 6]), np.sin(both[:, 6])], -1)[:, None]
        points = np.concatenate([corners, axis], 1)
        return cls(
            ids, velocities, points, centres, np.hypot(both[:, 3], both[:, 4]) / 2, np.tile(np.arange(len(ids)), 2)
        )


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

    label = LABEL["pedestrian"]

    def __post_init__(self) -> None:
        self.s_cum = pl.cumulative_length(self.path)
        self._update_box()

    def _update_box(self) -> None:
        x, y, yaw = pl.pose_at(self.path, self.s_cum, self.s)
        yaw = yaw if self.direction > 0 else yaw + np.pi
        self._box = np.array([x, y, self.size[2] / 2, *self.size, float(wrap_angle(yaw))])

    def box(self) -> np.ndarray:
        return self._box

    def velocity(self) -> np.ndarray:
        if not self.moving:
            return np.zeros(2)
        return self.speed * np.array([np.cos(self._box[6]), np.sin(self._box[6])])

    def claimed_box(self) -> np.ndarray:
        """(7,) footprint drivers must keep clear of for the next second: a walker on a crossing claims the
        rest of it (drivers see it early and stop instead of braking hard when it reaches their lane)."""
        if not (self.gated and self.moving):
            return self._box + np.pad(self.velocity(), (0, 5))
        end = self.path[-1] if self.direction > 0 else self.path[0]
        mid, length = (self._box[:2] + end) / 2, float(np.linalg.norm(end - self._box[:2])) + self.size[0]
        return np.array([*mid, *self._box[2:3], length, *self._box[4:6], self._box[6]])

    def step(self, traffic_clear: bool) -> None:
        if not self.moving:
            self.wait -= DT
            self.moving = self.wait <= 0 and (traffic_clear or not self.gated)
            return
        self.s += self.direction * self.speed * DT
        if not 0.0 <= self.s <= self.s_cum[-1]:
            self.s = float(np.clip(self.s, 0.0, self.s_cum[-1]))
            self.direction, self.moving, self.wait = -self.direction, False, 3.0
        self._update_box()


@dataclass
class StaticObject:
    track_id: int
    label: int
    box_world: np.ndarray  # (7,)

    def box(self) -> np.ndarray:
        return self.box_world

    def claimed_box(self) -> np.ndarray:
        return self.box_world

    def velocity(self) -> np.ndarray:
        return np.zeros(2)


def crossings_clear(
    walks: np.ndarray, centres: np.ndarray, velocities: np.ndarray, clearance: float = 8.0
) -> np.ndarray:
    """(P,) per crossing walk line (P, 2, 2): no moving vehicle approaching closer than ~4 s of travel and
    none still on or beside the crossing (within ``clearance`` of its centre)."""
    rel = walks.mean(1)[:, None] - centres[None]  # (P, N, 2)
    dist = np.linalg.norm(rel, axis=-1)
    speed = np.linalg.norm(velocities, axis=1)[None]
    approaching = (rel * velocities[None]).sum(-1) > 0
    blocking = (speed > 0.5) & approaching & (dist < np.maximum(10.0, 4.0 * speed))
    return ~np.any(blocking | (dist < clearance), axis=1)
