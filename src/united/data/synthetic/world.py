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
from united.data.synthetic.traffic import (DT, IDM, LABEL, SIZES, LaneFollower, Obstacles, Pedestrian, StaticObject,
                                           Vehicle, crossing_clear)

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
        v0 = 0.0 if self.rng.random() < tc.p_ego_standstill else float(self.rng.uniform(0.4, 1.0)) * net.lanes[net.route[0]].speed_limit
        self.expert = LaneFollower(net, net.route, config.ego_start_s, v0, 1e9, EGO_FRONT, EGO_WIDTH / 2, config.idm)
        self.ego_pose = self.expert.pose
        self.ego_v, self.ego_a, self.ego_yaw_rate = v0, 0.0, 0.0
        self._next_id = 0
        self.vehicles: list[Vehicle] = []
        self.pedestrians: list[Pedestrian] = []
        self.statics: list[StaticObject] = []
        self._spawn()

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
            if lane.connector or np.min(np.linalg.norm(self.route_points[::4, None] - lane.points[None], axis=-1)) > tc.spawn_radius:
                continue
            outer = any(lane.id in (r.forward[-1], r.backward[-1]) for r in net.roads)
            s = float(rng.uniform(3, tc.vehicle_gap[1]))
            while s < lane.length - 5.0:
                self._spawn_vehicle(lane.id, s, outer, taken)
                s += float(rng.uniform(*tc.vehicle_gap))
        if rng.random() < tc.p_stalled:
            self._spawn_stalled(taken)
        self._spawn_pedestrians()
        self._spawn_roadside()

    def _spawn_vehicle(self, lane_id: int, s: float, outer: bool, taken: list[np.ndarray], stalled: bool = False) -> None:
        rng, net = self.rng, self.network
        name = "bicycle" if outer and rng.random() < self.config.traffic.p_bicycle else (
            "truck" if rng.random() < self.config.traffic.p_truck else "car")
        name = "car" if stalled else name
        size = self._size(name)
        limit = net.lanes[lane_id].speed_limit
        v_des = 0.0 if stalled else (rng.uniform(3.5, 6.0) if name == "bicycle" else rng.uniform(0.8, 1.05) * limit)
        driver = LaneFollower(net, [lane_id], s, v_des * rng.uniform(0.5, 1.0), v_des, size[0] / 2, size[1] / 2,
                              self.config.idm, rng)
        xy = driver.pose[:2]
        if min(np.linalg.norm(xy - t) for t in taken) < 12.0:
            return
        taken.append(xy)
        driver.extend()
        self.vehicles.append(Vehicle(self._new_id(), LABEL[name], size, driver))

    def _spawn_stalled(self, taken: list[np.ndarray]) -> None:
        s_route = self.config.ego_start_s + float(self.rng.uniform(35, 80))
        k = int(np.searchsorted(self.expert.lane_starts, s_route, side="right") - 1)
        lane_id = self.network.route[min(k, len(self.network.route) - 1)]
        if not self.network.lanes[lane_id].connector:
            self._spawn_vehicle(lane_id, s_route - self.expert.lane_starts[k], False, taken, stalled=True)

    def _spawn_pedestrians(self) -> None:
        rng, tc, net = self.rng, self.config.traffic, self.network
        for cw in net.crosswalks:
            for _ in range(int(rng.integers(tc.peds_per_crosswalk[0], tc.peds_per_crosswalk[1] + 1))):
                walk = cw.walk if rng.random() < 0.5 else cw.walk[::-1].copy()
                walk = walk + rng.uniform(-1.0, 1.0) * (cw.polygon[0] - cw.polygon[1]) / 3.0  # spread along the band
                self.pedestrians.append(Pedestrian(self._new_id(), self._size("pedestrian"), walk,
                                                   float(rng.uniform(1.1, 1.6)), wait=float(rng.uniform(0, 6)), gated=True))
        for _ in range(int(rng.integers(tc.sidewalk_peds[0], tc.sidewalk_peds[1] + 1))):
            ref, s0, side = self._roadside_spot(margin=2.5)
            path = pl.offset(ref, side)
            s = pl.cumulative_length(path)
            keep = (s > s0 - 20) & (s < s0 + 20)
            if keep.sum() >= 2:
                self.pedestrians.append(Pedestrian(self._new_id(), self._size("pedestrian"), path[keep].copy(),
                                                   float(rng.uniform(1.0, 1.5)), s=float(rng.uniform(0, 20))))

    def _roadside_spot(self, margin: float) -> tuple[np.ndarray, float, float]:
        """A random road reference, arc length and signed lateral offset just beyond the kerb."""
        road = self.network.roads[int(self.rng.integers(len(self.network.roads)))]
        length = pl.cumulative_length(road.reference)[-1]
        side = float(self.rng.choice([-1, 1])) * (self.network.lanes_per_direction * self.network.lane_width + margin)
        return road.reference, float(self.rng.uniform(10, max(10.5, length - 10))), side

    def _spawn_roadside(self) -> None:
        rng, tc = self.rng, self.config.traffic
        kinds = ["parked"] * int(rng.integers(tc.parked[0], tc.parked[1] + 1)) + [
            str(rng.choice(["traffic_cone", "barrier"])) for _ in range(int(rng.integers(tc.statics[0], tc.statics[1] + 1)))]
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

    def _agents(self) -> list:
        return [*self.vehicles, *self.pedestrians, *self.statics]

    def _obstacles(self, agents: list) -> Obstacles:
        ids = np.array([-1] + [a.track_id for a in agents])
        boxes = np.stack([self.ego_box()] + [a.box() for a in agents])
        yaw = self.ego_pose[2]
        vel = np.stack([self.ego_v * np.array([np.cos(yaw), np.sin(yaw)])] + [a.velocity() for a in agents])
        return Obstacles.from_boxes(ids, boxes, vel)

    def step(self, ego_command: EgoControl | np.ndarray | None = None) -> None:
        obstacles = self._obstacles(self._agents())
        accels = [v.driver.plan_accel(obstacles, v.track_id, self.time) for v in self.vehicles]
        moving = np.isin(obstacles.ids, [-1] + [v.track_id for v in self.vehicles])
        vehicle_obstacles = Obstacles(obstacles.ids[moving], obstacles.centres[moving],
                                      obstacles.velocities[moving], obstacles.points[moving])
        for ped in self.pedestrians:
            ped.step(crossing_clear(ped.path[[0, -1]], vehicle_obstacles))
        self._step_ego(ego_command, obstacles)
        for vehicle, a in zip(self.vehicles, accels):
            vehicle.driver.advance(a)
        self.vehicles = [v for v in self.vehicles if v.driver.extend()]  # dead ends leave the map
        self.time += DT

    def _step_ego(self, command: EgoControl | np.ndarray | None, obstacles: Obstacles) -> None:
        before_pose, before_v = self.ego_pose.copy(), self.ego_v
        if command is None:
            self.expert.advance(self.expert.plan_accel(obstacles, -1, self.time))
            self.ego_pose = self.expert.pose
        elif isinstance(command, EgoControl):
            x, y, yaw = self.ego_pose
            v = max(0.0, before_v + command.acceleration * DT)
            yaw_new = yaw + before_v / EGO_WHEELBASE * np.tan(command.steering) * DT
            self.ego_pose = np.array([x + before_v * np.cos(yaw) * DT, y + before_v * np.sin(yaw) * DT,
                                      float(wrap_angle(yaw_new))])
        else:
            self.ego_pose = self._track_trajectory(np.asarray(command, np.float64))
        displacement = np.linalg.norm(self.ego_pose[:2] - before_pose[:2])
        self.ego_v = float(self.expert.v if command is None else displacement / DT)
        self.ego_a = (self.ego_v - before_v) / DT
        self.ego_yaw_rate = float(wrap_angle(self.ego_pose[2] - before_pose[2])) / DT
        if command is not None:  # keep the expert's route position in sync for a later hand-back
            self.expert.s, self.expert.v = self.route_progress(), self.ego_v

    def _track_trajectory(self, poses: np.ndarray) -> np.ndarray:
        if poses.ndim != 2 or poses.shape[1] != 3 or not np.isfinite(poses).all():
            raise ValueError(f"ego_command trajectory must be a finite (K, 3) array of x, y, yaw, got {poses.shape}")
        t = np.arange(len(poses) + 1) * FRAME_DT
        full = np.concatenate([np.zeros((1, 3)), poses])
        yaw = np.unwrap(full[:, 2])
        local = np.array([np.interp(DT, t, full[:, 0]), np.interp(DT, t, full[:, 1]), np.interp(DT, t, yaw)])
        x, y, yaw0 = self.ego_pose
        c, s = np.cos(yaw0), np.sin(yaw0)
        return np.array([x + c * local[0] - s * local[1], y + s * local[0] + c * local[1], float(wrap_angle(yaw0 + local[2]))])

    def route_progress(self) -> float:
        """Arc length of the route point nearest to the rear axle."""
        d = np.linalg.norm(self.route_points - self.ego_pose[:2], axis=1)
        return float(self.route_s[int(d.argmin())])

    def snapshot(self) -> Snapshot:
        agents = self._agents()
        boxes = np.stack([a.box() for a in agents]) if agents else np.zeros((0, 7))
        vel = np.stack([a.velocity() for a in agents]) if agents else np.zeros((0, 2))
        red = [lane.id for lane in self.network.lanes.values()
               if lane.connector and self.network.light_state(lane, self.time) == RED]
        return Snapshot(self.time, self.ego_pose.copy(), np.array([self.ego_v, 0.0]),
                        np.array([self.ego_a, self.ego_v * self.ego_yaw_rate]), self.expert.s,
                        np.array([a.track_id for a in agents], np.int64), np.array([a.label for a in agents], np.int64),
                        boxes, vel, np.array(red, np.int64))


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
