"""The 10 Hz traffic simulator: a road network, its agents and the ego (expert or externally driven).

``World.step(ego_command=None)`` advances 0.1 s. ``ego_command`` may be
  * ``None``: the expert drives (route following, IDM speed control, signals, curve speeds);
  * ``EgoControl(acceleration, steering)``: a kinematic bicycle at the rear axle (wheelbase 3.089 m);
  * an ``(K, 3)`` array of target poses ``x, y, yaw`` in the current ego frame at 0.5 s spacing (a planner's
    output): the ego moves to the trajectory's pose 0.1 s ahead (perfect tracking, linear interpolation).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from united.data.geometry import wrap_angle
from united.data.schema import FRAME_DT
from united.data.synthetic import polyline as pl
from united.data.synthetic.roads import RED, RoadConfig, RoadNetwork, build_network
from united.data.synthetic.traffic import (
    DT,
    IDM,
    LABEL,
    SIZES,
    Fleet,
    Obstacles,
    Pedestrian,
    StaticObject,
    crossings_clear,
)

# nuPlan Chrysler Pacifica; the ego frame origin is the rear axle.
EGO_LENGTH, EGO_WIDTH, EGO_HEIGHT = 5.176, 2.297, 1.777
EGO_REAR_TO_CENTRE, EGO_FRONT, EGO_WHEELBASE = 1.461, 4.049, 3.089


@dataclass(frozen=True)
class TrafficConfig:
    vehicle_gap: tuple[float, float] = (18.0, 70.0)  # spacing of spawned vehicles along a lane (m)
    spawn_radius: float = 120.0  # lanes farther than this from the route stay empty
    p_truck: float = 0.12
    p_bicycle: float = 0.3  # share of outer-lane spawns that are cyclists
    p_stalled: float = 0.3  # a stopped car on the ego lane ahead
    p_ego_standstill: float = 0.15
    peds_per_crosswalk: tuple[int, int] = (0, 2)
    sidewalk_peds: tuple[int, int] = (0, 4)
    parked: tuple[int, int] = (0, 6)
    statics: tuple[int, int] = (0, 4)


@dataclass(frozen=True)
class WorldConfig:
    roads: RoadConfig = field(default_factory=RoadConfig)
    traffic: TrafficConfig = field(default_factory=TrafficConfig)
    ego_start_s: float = 45.0
    idm: IDM = field(default_factory=IDM)


@dataclass(frozen=True)
class EgoControl:
    acceleration: float  # m/s^2 along the heading
    steering: float  # front wheel angle, rad (positive: left)


@dataclass
class Snapshot:
    """World-frame state at one instant (what the ground truth and the renderer read)."""

    time: float
    ego_pose: np.ndarray  # (3,) rear axle x, y, yaw
    ego_velocity: np.ndarray  # (2,) ego frame
    ego_acceleration: np.ndarray  # (2,) ego frame
    ego_route_s: float  # rear axle arc length along the route
    track_ids: np.ndarray  # (N,)
    labels: np.ndarray  # (N,)
    boxes: np.ndarray  # (N, 7) world
    velocities: np.ndarray  # (N, 2) world
    red_lanes: np.ndarray  # ids of connectors whose signal is red


class World:
    def __init__(self, seed: int | np.random.Generator, config: WorldConfig = WorldConfig()) -> None:
        self.rng = np.random.default_rng(seed)
        self.config = config
        self.network: RoadNetwork = build_network(self.rng, config.roads)
        self.time = 0.0
        net = self.network
        self.route_points = pl.concat([net.lanes[i].points for i in net.route])
        self.route_s = pl.cumulative_length(self.route_points)
        tc = config.traffic
        limit = net.lanes[net.route[0]].speed_limit
        v0 = 0.0 if self.rng.random() < tc.p_ego_standstill else float(self.rng.uniform(0.4, 1.0)) * limit
        # Row 0 of the fleet is the expert ego on its route (reference point: rear axle), driving at each lane's
        # speed limit (PDM-Closed's target); agents follow.
        self.fleet = Fleet(net, config.idm, self.rng)
        self.fleet.add(
            net.route,
            config.ego_start_s,
            v0,
            np.inf,
            np.array([EGO_LENGTH, EGO_WIDTH, EGO_HEIGHT]),
            -1,
            -1,
            front=EGO_FRONT,
            extendable=False,
        )
        self.fleet.v[0] = self._comfortable_start(v0)
        self.ego_pose = self.fleet.poses()[0]
        self.ego_v, self.ego_a, self.ego_yaw_rate = float(self.fleet.v[0]), 0.0, 0.0
        self._next_id = 0
        self.pedestrians: list[Pedestrian] = []
        self.statics: list[StaticObject] = []
        self._spawn()

    def _comfortable_start(self, v0: float, b: float = 1.5) -> float:
        """Cap the ego's initial speed so that it can stop at the first stop line and meet the curves and speed
        limits ahead braking at ``b`` (the logged expert must be comfortable from its first frame)."""
        path = self.fleet.paths[0]
        gap = path.signal_s[path.signal_s > self.fleet.s[0]] - self.fleet.s[0] - EGO_FRONT - 2.0
        stop = float(np.sqrt(2 * b * max(gap[0], 0.0))) if len(gap) else np.inf
        return min(v0, stop, float(self.fleet.curve_limits()[0][0]))

    # ---------------------------------------------------------------- spawning
    def _new_id(self) -> int:
        self._next_id += 1
        return self._next_id - 1

    def _size(self, name: str) -> np.ndarray:
        return np.asarray(SIZES[name]) * self.rng.uniform(0.92, 1.08, 3)

    def _spawn(self) -> None:
        rng, tc, net = self.rng, self.config.traffic, self.network
        ego_xy = self.ego_pose[:2]
        taken: list[np.ndarray] = [ego_xy + 1.461 * np.array([np.cos(self.ego_pose[2]), np.sin(self.ego_pose[2])])]
        for lane in net.lanes.values():
            if (
                lane.connector
                or np.min(np.linalg.norm(self.route_points[::4, None] - lane.points[None], axis=-1)) > tc.spawn_radius
            ):
                continue
            outer = any(lane.id in (r.forward[-1], r.backward[-1]) for r in net.roads)
            s = float(rng.uniform(3, tc.vehicle_gap[1]))
            while s < lane.length - 5.0:
                self._spawn_vehicle(lane.id, s, outer, taken)
                s += float(rng.uniform(*tc.vehicle_gap))
        if rng.random() < tc.p_stalled:
            self._spawn_stalled(taken)
        self.fleet.extend()
        self._spawn_pedestrians()
        self._spawn_roadside()

    def _spawn_vehicle(
        self, lane_id: int, s: float, outer: bool, taken: list[np.ndarray], stalled: bool = False
    ) -> None:
        rng, net = self.rng, self.network
        name = (
            "bicycle"
            if outer and rng.random() < self.config.traffic.p_bicycle
            else ("truck" if rng.random() < self.config.traffic.p_truck else "car")
        )
        name = "car" if stalled else name
        size = self._size(name)
        # cars keep to 80-100 % of each lane's limit, cyclists to their own speed (below every limit)
        share = 1.0 if stalled or name == "bicycle" else float(rng.uniform(0.8, 1.0))
        v_des = 0.0 if stalled else (float(rng.uniform(3.5, 6.0)) if name == "bicycle" else np.inf)
        v = min(v_des, share * net.lanes[lane_id].speed_limit) * rng.uniform(0.5, 1.0)
        lane = net.lanes[lane_id]
        xy = pl.pose_at(lane.points, lane.s, s)[:2]
        if min(np.linalg.norm(xy - t) for t in taken) < 12.0:
            return
        taken.append(xy)
        self.fleet.add([lane_id], s, v, v_des, size, self._new_id(), LABEL[name], limit_share=share)

    def _spawn_stalled(self, taken: list[np.ndarray]) -> None:
        s_route = self.config.ego_start_s + float(self.rng.uniform(35, 80))
        starts = np.cumsum([0.0] + [self.network.lanes[i].length for i in self.network.route])
        k = min(int(np.searchsorted(starts, s_route, side="right") - 1), len(self.network.route) - 1)
        lane_id = self.network.route[k]
        if not self.network.lanes[lane_id].connector:
            self._spawn_vehicle(lane_id, s_route - starts[k], False, taken, stalled=True)

    def _spawn_pedestrians(self) -> None:
        rng, tc, net = self.rng, self.config.traffic, self.network
        for cw in net.crosswalks:
            for _ in range(int(rng.integers(tc.peds_per_crosswalk[0], tc.peds_per_crosswalk[1] + 1))):
                walk = cw.walk if rng.random() < 0.5 else cw.walk[::-1].copy()
                walk = walk + rng.uniform(-1.0, 1.0) * (cw.polygon[0] - cw.polygon[1]) / 3.0  # spread along the band
                self.pedestrians.append(
                    Pedestrian(
                        self._new_id(),
                        self._size("pedestrian"),
                        walk,
                        float(rng.uniform(1.1, 1.6)),
                        wait=float(rng.uniform(0, 6)),
                        gated=True,
                    )
                )
        for _ in range(int(rng.integers(tc.sidewalk_peds[0], tc.sidewalk_peds[1] + 1))):
            ref, s0, side = self._roadside_spot(margin=2.5)
            path = pl.offset(ref, side)
            s = pl.cumulative_length(path)
            keep = (s > s0 - 20) & (s < s0 + 20)
            if keep.sum() >= 2:
                self.pedestrians.append(
                    Pedestrian(
                        self._new_id(),
                        self._size("pedestrian"),
                        path[keep].copy(),
                        float(rng.uniform(1.0, 1.5)),
                        s=float(rng.uniform(0, 20)),
                    )
                )

    def _roadside_spot(self, margin: float) -> tuple[np.ndarray, float, float]:
        """A random road reference, arc length and signed lateral offset just beyond the kerb."""
        road = self.network.roads[int(self.rng.integers(len(self.network.roads)))]
        length = pl.cumulative_length(road.reference)[-1]
        side = float(self.rng.choice([-1, 1])) * (self.network.lanes_per_direction * self.network.lane_width + margin)
        return road.reference, float(self.rng.uniform(10, max(10.5, length - 10))), side

    def _spawn_roadside(self) -> None:
        rng, tc = self.rng, self.config.traffic
        kinds = ["parked"] * int(rng.integers(tc.parked[0], tc.parked[1] + 1)) + [
            str(rng.choice(["traffic_cone", "barrier"]))
            for _ in range(int(rng.integers(tc.statics[0], tc.statics[1] + 1)))
        ]
        for kind in kinds:
            name = "car" if kind == "parked" else kind
            size = self._size(name)
            ref, s, side = self._roadside_spot(margin=size[1] / 2 + 0.3)
            x, y, yaw = pl.pose_at(ref, pl.cumulative_length(ref), s)
            xy = np.array([x, y]) + side * np.array([-np.sin(yaw), np.cos(yaw)])
            if self._near_junction(xy):
                continue
            self.statics.append(StaticObject(self._new_id(), LABEL[name], np.array([*xy, size[2] / 2, *size, yaw])))

    def _near_junction(self, xy: np.ndarray) -> bool:
        reach = self.network.lanes_per_direction * self.network.lane_width + 12.0
        return any(np.linalg.norm(xy - j.centre) < reach for j in self.network.intersections)

    # ---------------------------------------------------------------- stepping
    def ego_box(self) -> np.ndarray:
        x, y, yaw = self.ego_pose
        c = np.array([x, y]) + EGO_REAR_TO_CENTRE * np.array([np.cos(yaw), np.sin(yaw)])
        return np.array([*c, EGO_HEIGHT / 2, EGO_LENGTH, EGO_WIDTH, EGO_HEIGHT, yaw])

    def _others(self) -> list:
        return [*self.pedestrians, *self.statics]

    def _obstacles(self) -> Obstacles:
        """Ego first, then the fleet (both predicted 1 s ahead: ego at constant velocity, vehicles along
        their paths), then pedestrians and statics (their claimed footprints, see Pedestrian.claimed_box)."""
        others = self._others()
        yaw = self.ego_pose[2]
        ego_vel = self.ego_v * np.array([np.cos(yaw), np.sin(yaw)])
        other_vel = np.array([o.velocity() for o in others]).reshape(-1, 2)
        other_boxes = np.array([o.box() for o in others]).reshape(-1, 7)
        ego = self.ego_box()[None]
        ids = np.concatenate([self.fleet.track_ids, [o.track_id for o in others]]).astype(np.int64)
        boxes = np.concatenate([ego, self.fleet.boxes()[1:], other_boxes])
        claimed = np.array([o.claimed_box() for o in others]).reshape(-1, 7)
        ahead = np.concatenate([ego + np.pad(ego_vel, (0, 5)), self.fleet.boxes(ahead=1.0)[1:], claimed])
        vel = np.concatenate([ego_vel[None], self.fleet.velocities()[1:], other_vel])
        return Obstacles.from_boxes(ids, boxes, ahead, vel)

    def step(self, ego_command: EgoControl | np.ndarray | None = None) -> None:
        obstacles = self._obstacles()
        accels = self.fleet.plan_accel(obstacles, self.time)
        moving = slice(0, len(self.fleet))  # the ego and the vehicles come first in the obstacles
        walks = np.array([p.path[[0, -1]] for p in self.pedestrians]).reshape(-1, 2, 2)
        clear = crossings_clear(walks, obstacles.centres[moving], obstacles.velocities[moving])
        for ped, ok in zip(self.pedestrians, clear):
            ped.step(bool(ok))
        before_pose, before_v = self.ego_pose.copy(), self.ego_v
        self.fleet.advance(accels)
        self._move_ego(ego_command)
        self.ego_v = self._ego_speed(ego_command, before_pose, before_v)
        self.ego_a = (self.ego_v - before_v) / DT
        self.ego_yaw_rate = float(wrap_angle(self.ego_pose[2] - before_pose[2])) / DT
        if ego_command is not None:  # keep the expert's route position in sync for a later hand-back
            self.fleet.s[0], self.fleet.v[0], self.fleet.a[0] = self.route_progress(), self.ego_v, self.ego_a
        self.fleet.keep(self.fleet.extend())  # dead ends leave the map
        self.time += DT

    def _ego_speed(self, command: EgoControl | np.ndarray | None, before_pose: np.ndarray, before_v: float) -> float:
        if command is None:
            return float(self.fleet.v[0])
        if isinstance(command, EgoControl):  # the bicycle moved with the old speed; the new one applies next step
            return max(0.0, before_v + command.acceleration * DT)
        return float(np.linalg.norm(self.ego_pose[:2] - before_pose[:2])) / DT

    def _move_ego(self, command: EgoControl | np.ndarray | None) -> None:
        if command is None:
            self.ego_pose = self.fleet.poses()[0]
        elif isinstance(command, EgoControl):
            x, y, yaw = self.ego_pose
            yaw_new = yaw + self.ego_v / EGO_WHEELBASE * np.tan(command.steering) * DT
            self.ego_pose = np.array(
                [x + self.ego_v * np.cos(yaw) * DT, y + self.ego_v * np.sin(yaw) * DT, float(wrap_angle(yaw_new))]
            )
        else:
            self.ego_pose = self._track_trajectory(np.asarray(command, np.float64))

    def _track_trajectory(self, poses: np.ndarray) -> np.ndarray:
        if poses.ndim != 2 or poses.shape[1] != 3 or not np.isfinite(poses).all():
            raise ValueError(f"ego_command trajectory must be a finite (K, 3) array of x, y, yaw, got {poses.shape}")
        t = np.arange(len(poses) + 1) * FRAME_DT
        full = np.concatenate([np.zeros((1, 3)), poses])
        yaw = np.unwrap(full[:, 2])
        local = np.array([np.interp(DT, t, full[:, 0]), np.interp(DT, t, full[:, 1]), np.interp(DT, t, yaw)])
        x, y, yaw0 = self.ego_pose
        c, s = np.cos(yaw0), np.sin(yaw0)
        return np.array(
            [x + c * local[0] - s * local[1], y + s * local[0] + c * local[1], float(wrap_angle(yaw0 + local[2]))]
        )

    def route_progress(self) -> float:
        """Arc length of the route point nearest to the rear axle."""
        d = np.linalg.norm(self.route_points - self.ego_pose[:2], axis=1)
        return float(self.route_s[int(d.argmin())])

    def snapshot(self) -> Snapshot:
        others = self._others()
        boxes = np.concatenate([self.fleet.boxes()[1:], np.array([o.box() for o in others]).reshape(-1, 7)])
        vel = np.concatenate([self.fleet.velocities()[1:], np.array([o.velocity() for o in others]).reshape(-1, 2)])
        ids = np.concatenate([self.fleet.track_ids[1:], [o.track_id for o in others]]).astype(np.int64)
        labels = np.concatenate([self.fleet.labels[1:], [o.label for o in others]]).astype(np.int64)
        red = [
            lane.id
            for lane in self.network.lanes.values()
            if lane.connector and self.network.light_state(lane, self.time) == RED
        ]
        return Snapshot(
            self.time,
            self.ego_pose.copy(),
            np.array([self.ego_v, 0.0]),
            np.array([self.ego_a, self.ego_v * self.ego_yaw_rate]),
            float(self.fleet.s[0]),
            ids,
            labels,
            boxes,
            vel,
            np.array(red, np.int64),
        )


def simulate(world: World, frames: int, warmup_s: float = 2.0, frame_dt: float = FRAME_DT) -> list[Snapshot]:
    """Run the expert and keep one snapshot every ``frame_dt`` after a warm-up that settles the traffic."""
    per_frame = int(round(frame_dt / DT))
    for _ in range(int(round(warmup_s / DT))):
        world.step()
    snaps = [world.snapshot()]
    while len(snaps) < frames:
        for _ in range(per_frame):
            world.step()
        snaps.append(world.snapshot())
    return snaps
