"""The CARLA leaderboard's route criteria on the synthetic world, and the route record they produce.

Definitions and constants follow scenario_runner's atomic_criteria.py and timer.py as the Bench2Drive fork of
the leaderboard uses them (leaderboard/scenarios/route_scenario.py ``_create_test_criteria``), the record and its
score follow leaderboard/utils/statistics_manager.py (``compute_route_statistics``):

* RouteCompletionTest: route points passed (window 2); complete above 99 % within 10 m of the target.
* CollisionTest: ego footprint overlapping another's; not counted below 0.1 m/s ego speed, the same actor again
  within 5 s or anything within 5 m of the last collision; vehicles / pedestrians / everything static (cones,
  barriers and parked cars, which Bench2Drive spawns as static meshes) -> 0.60 / 0.50 / 0.65.
* RunningRedLightTest: the segment behind the car (0.8 to 1 + half its length) crossing a red stop line
  (0.6 lane widths either side of the lane centre) within 15 m, driving along the lane; a light counts once in a row.
* OutsideRouteLanesTest: distance along the route driven with the car's centre farther than half a lane width +
  0.5 m from every lane, or in a lane heading against it (beyond 120 deg; not inside junctions); penalty
  1 - percentage / 100.
* InRouteTest: 30 m from the route (nearest of the next 5 points) or more than 30 % of it beyond 15 m ends the
  route ("Agent deviated from the route"). ActorBlockedTest: below 0.1 m/s for 60 s ends it ("Agent got
  blocked"). RouteTimeoutBehavior: 300 s plus, per metre advanced, the time at 10 % of the speed limit.
* Stop signs: the synthetic world has none, so ``stop_infraction`` stays empty; the minimum-speed test is
  'unused' in Bench2Drive's penalties and is not run.

The world is not a physics engine: cars pass through each other, so a collision is an overlap event.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import shapely

from united.closedloop.routes import Route
from united.data.geometry import box_polygon_xy, wrap_angle
from united.data.synthetic.roads import RED
from united.data.synthetic.world import World
from united.metrics.bench2drive import PENALTY

# statistics_manager.py RouteRecord: every PENALTY_NAME_DICT value, plus route_timeout
INFRACTION_KEYS = (
    "collisions_layout",
    "collisions_pedestrian",
    "collisions_vehicle",
    "red_light",
    "stop_infraction",
    "outside_route_lanes",
    "min_speed_infractions",
    "yield_emergency_vehicle_infractions",
    "scenario_timeouts",
    "route_dev",
    "vehicle_blocked",
    "route_timeout",
)
COLLISION_KEY = {"vehicle": "collisions_vehicle", "pedestrian": "collisions_pedestrian", "static": "collisions_layout"}


@dataclass
class EgoSample:
    """The ego at one world step: box centre (CARLA's vehicle location), heading, speed, footprint."""

    time: float
    location: np.ndarray  # (2,)
    yaw: float
    speed: float
    box: np.ndarray  # (7,) world

    @classmethod
    def of(cls, world: World) -> EgoSample:
        box = world.ego_box()
        return cls(float(world.time), box[:2].copy(), float(box[6]), float(world.ego_v), box)

    @property
    def forward(self) -> np.ndarray:
        return np.array([np.cos(self.yaw), np.sin(self.yaw)])


@dataclass
class Event:
    key: str  # record key of INFRACTION_KEYS
    message: str
    time: float
    location: np.ndarray


def _loc(p: np.ndarray) -> str:
    return f"(x={p[0]:.3f}, y={p[1]:.3f}, z=0.0)"


def _passed(route: Route, index: int, window: int, location: np.ndarray, first: int | None = None) -> int:
    """Last route index in ``first..index + window`` whose point the location has passed (dot product > 0)."""
    start = index if first is None else first
    ids = np.arange(start, min(index + window + 1, len(route.points)))
    ahead = ((location - route.points[ids]) * route.forward[ids]).sum(1) > 0
    return int(ids[ahead].max()) if ahead.any() else index


class RouteCompletion:
    WINDOWS_SIZE, DISTANCE_THRESHOLD, PERCENTAGE_THRESHOLD = 2, 10.0, 99

    def __init__(self, route: Route) -> None:
        self.route, self.index, self.value, self.success = route, 0, 0.0, False
        self.percent = 100 * route.accum / route.length

    def update(self, ego: EgoSample) -> None:
        if self.success:
            return
        self.index = _passed(self.route, self.index, self.WINDOWS_SIZE, ego.location)
        self.value = round(float(self.percent[self.index]), 2)
        if (
            self.value > self.PERCENTAGE_THRESHOLD
            and np.linalg.norm(ego.location - self.route.points[-1]) < self.DISTANCE_THRESHOLD
        ):
            self.value, self.success = 100.0, True


class RouteTimeout:
    MIN_TIMEOUT, TIMEOUT_ROUTE_PERC, WINDOWS_SIZE = 300.0, 10, 3

    def __init__(self, route: Route, start_time: float, min_timeout: float = MIN_TIMEOUT) -> None:
        self.route, self.start, self.index, self.limit, self.timeout = route, start_time, 0, min_timeout, False

    def update(self, ego: EgoSample) -> None:
        new = _passed(self.route, self.index, self.WINDOWS_SIZE, ego.location)
        if new > self.index:
            dist = self.route.accum[new] - self.route.accum[self.index]
            self.limit += dist / (self.route.speed_limit[new] * self.TIMEOUT_ROUTE_PERC / 100)
            self.index = new
        self.timeout = ego.time - self.start > self.limit


class InRoute:
    MAX_ROUTE_PERCENTAGE, WINDOWS_SIZE = 30, 5

    def __init__(self, route: Route, offroad_max: float = 30.0) -> None:
        self.route, self.max, self.min = route, offroad_max, offroad_max / 2
        self.index, self.out_distance, self.safe = 0, 0.0, True

    def update(self, ego: EgoSample) -> Event | None:
        ids = np.arange(self.index, min(self.index + self.WINDOWS_SIZE + 1, len(self.route.points)))
        d = np.linalg.norm(self.route.points[ids] - ego.location, axis=1)
        closest = int(ids[len(d) - 1 - int(np.argmin(d[::-1]))])  # the official loop keeps the last minimum
        shortest = float(d.min())
        off = shortest >= self.max
        if not off:
            self.safe = shortest < self.min
        if closest != self.index:
            if not self.safe:
                self.out_distance += self.route.accum[closest] - self.route.accum[self.index]
                off = off or 100 * self.out_distance / self.route.length > self.MAX_ROUTE_PERCENTAGE
            self.index = closest
        if off:
            return Event("route_dev", f"Agent deviated from the route at {_loc(ego.location)}", ego.time, ego.location)
        return None


class Blocked:
    def __init__(self, min_speed: float = 0.1, max_time: float = 60.0) -> None:
        self.min_speed, self.max_time, self.last_valid = min_speed, max_time, None

    def update(self, ego: EgoSample) -> Event | None:
        if ego.speed < self.min_speed and self.last_valid is not None:
            if ego.time - self.last_valid > self.max_time:
                return Event("vehicle_blocked", f"Agent got blocked at {_loc(ego.location)}", ego.time, ego.location)
        else:
            self.last_valid = ego.time
        return None


class Collisions:
    COLLISION_RADIUS, MAX_ID_TIME, EPSILON = 5.0, 5.0, 0.1

    def __init__(self) -> None:
        self.last_id, self.last_time, self.last_location = None, None, None

    @staticmethod
    def obstacles(world: World) -> tuple[np.ndarray, np.ndarray, list[str]]:
        """ids (N,), world boxes (N, 7) and kinds of everything but the ego."""
        fleet = world.fleet
        ids = [
            *fleet.track_ids[1:].tolist(),
            *(p.track_id for p in world.pedestrians),
            *(s.track_id for s in world.statics),
        ]
        boxes = np.concatenate(
            [
                fleet.boxes()[1:],
                np.array([p.box() for p in world.pedestrians]).reshape(-1, 7),
                np.array([s.box() for s in world.statics]).reshape(-1, 7),
            ]
        )
        kinds = (
            ["vehicle"] * (len(fleet) - 1) + ["pedestrian"] * len(world.pedestrians) + ["static"] * len(world.statics)
        )
        return np.asarray(ids, np.int64), boxes, kinds

    def update(self, ego: EgoSample, ids: np.ndarray, boxes: np.ndarray, kinds: list[str]) -> list[Event]:
        if self.last_location is not None and np.linalg.norm(ego.location - self.last_location) > self.COLLISION_RADIUS:
            self.last_location = None
        if self.last_id is not None and ego.time - self.last_time > self.MAX_ID_TIME:
            self.last_id = None
        if not len(boxes):
            return []
        near = np.linalg.norm(boxes[:, :2] - ego.location, axis=1) < 15.0
        ego_poly = shapely.polygons(box_polygon_xy(ego.box[None]))[0]
        hits = np.flatnonzero(near)[shapely.intersects(ego_poly, shapely.polygons(box_polygon_xy(boxes[near])))]
        events = []
        for i in hits:  # the collision sensor reports every contact; the same filters apply to each
            if ids[i] == self.last_id or self.last_location is not None or ego.speed < self.EPSILON:
                continue
            self.last_id, self.last_time, self.last_location = int(ids[i]), ego.time, ego.location.copy()
            kind = kinds[i]
            events.append(
                Event(
                    COLLISION_KEY[kind],
                    f"Agent collided against object with type={kind} and id={int(ids[i])} at {_loc(ego.location)}",
                    ego.time,
                    ego.location,
                )
            )
        return events


def _segments_cross(p: np.ndarray, q: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N,) whether segment p-q (2,) meets each segment a-b (N, 2) (collinear touching counts)."""

    def orient(u, v, w):
        return np.sign(
            (v[..., 0] - u[..., 0]) * (w[..., 1] - u[..., 1]) - (v[..., 1] - u[..., 1]) * (w[..., 0] - u[..., 0])
        )

    o1, o2 = orient(p, q, a), orient(p, q, b)
    o3, o4 = orient(a, b, p), orient(a, b, q)
    return (o1 != o2) & (o3 != o4) | ((o1 == 0) & (o2 == 0))


class RedLights:
    DISTANCE_LIGHT = 15.0

    def __init__(self, world: World) -> None:
        net = world.network
        self.net = net
        signalled = [lane for lane in net.lanes.values() if lane.light is not None]
        self.keys = [lane.light for lane in signalled]
        start = np.array([lane.points[0] for lane in signalled]).reshape(-1, 2)
        d = np.array([lane.points[1] - lane.points[0] for lane in signalled]).reshape(-1, 2)
        self.direction = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
        half = (
            0.6
            * np.array([lane.width for lane in signalled])[:, None]
            * np.stack([-self.direction[:, 1], self.direction[:, 0]], -1)
        )
        self.centre, self.left, self.right = start, start + half, start - half
        self.last_light = None

    def update(self, ego: EgoSample, half_length: float) -> Event | None:
        if not self.keys:
            return None
        fwd = ego.forward
        tail_close, tail_far = ego.location - 0.8 * half_length * fwd, ego.location - (half_length + 1.0) * fwd
        red = np.array([self.net.arm_state(j, arm, ego.time) == RED for j, arm in self.keys])
        candidate = (
            red
            & (np.linalg.norm(self.centre - ego.location, axis=1) <= self.DISTANCE_LIGHT)
            & ((self.direction @ fwd) > 0)
            & np.array([k != self.last_light for k in self.keys])
        )
        crossing = np.flatnonzero(candidate & _segments_cross(tail_close, tail_far, self.left, self.right))
        if not len(crossing):
            return None
        self.last_light = self.keys[int(crossing[0])]
        j, arm = self.last_light
        return Event(
            "red_light",
            f"Agent ran a red light {j}_{arm} at {_loc(self.centre[crossing[0]])}",
            ego.time,
            self.centre[crossing[0]].copy(),
        )


class OutsideRouteLanes:
    ALLOWED_OUT_DISTANCE, MAX_VEHICLE_ANGLE, WINDOWS_SIZE = 0.5, 120.0, 3

    def __init__(self, world: World, route: Route) -> None:
        lanes = list(world.network.lanes.values())
        self.a = np.concatenate([lane.points[:-1] for lane in lanes])
        self.b = np.concatenate([lane.points[1:] for lane in lanes])
        n = [len(lane.points) - 1 for lane in lanes]
        self.half_width = np.repeat([lane.width / 2 for lane in lanes], n)
        self.junction = np.repeat([lane.connector for lane in lanes], n)
        d = self.b - self.a
        self.yaw = np.arctan2(d[:, 1], d[:, 0])
        self.route, self.index, self.total, self.wrong = route, 0, 0.0, 0.0
        self.outside = False

    def _state(self, ego: EgoSample) -> bool:
        """Outside every driving lane, or in a lane that heads against the car (outside junctions)."""
        d = self.b - self.a
        t = np.clip(((ego.location - self.a) * d).sum(1) / np.maximum((d * d).sum(1), 1e-9), 0.0, 1.0)
        dist = np.linalg.norm(self.a + t[:, None] * d - ego.location, axis=1)
        k = int(np.argmin(dist))
        if dist[k] > self.half_width[k] + self.ALLOWED_OUT_DISTANCE:
            return True
        angle = abs(np.degrees(float(wrap_angle(ego.yaw - self.yaw[k]))))
        return bool(not self.junction[k] and angle > self.MAX_VEHICLE_ANGLE)

    def update(self, ego: EgoSample) -> None:
        self.outside = self._state(ego)
        new = _passed(self.route, self.index, self.WINDOWS_SIZE, ego.location, first=self.index + 1)
        if new > self.index:
            step = float(np.linalg.norm(self.route.points[new] - self.route.points[self.index]))
            self.total += step
            self.wrong += step if self.outside else 0.0
            self.index = new

    @property
    def percentage(self) -> float:
        return 100 * self.wrong / self.total if self.total else 0.0

    def message(self) -> str:
        return (
            f"Agent went outside its route lanes for about {round(self.wrong, 3)} meters "
            f"({round(self.percentage, 2)}% of the completed route)"
        )


@dataclass
class RouteMonitor:
    """Every route criterion of one drive; ``update`` once per world step, ``record`` at the end."""

    world: World
    route: Route
    min_timeout: float = RouteTimeout.MIN_TIMEOUT
    events: list[Event] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.completion = RouteCompletion(self.route)
        self.timeout = RouteTimeout(self.route, float(self.world.time), self.min_timeout)
        self.in_route, self.blocked, self.collisions = InRoute(self.route), Blocked(), Collisions()
        self.red_lights, self.outside = RedLights(self.world), OutsideRouteLanes(self.world, self.route)
        self.failure = ""

    @property
    def done(self) -> bool:
        return self.completion.success or bool(self.failure)

    def update(self) -> list[Event]:
        ego = EgoSample.of(self.world)
        new = self.collisions.update(ego, *Collisions.obstacles(self.world))
        red = self.red_lights.update(ego, float(ego.box[3]) / 2)
        new += [red] if red else []
        self.outside.update(ego)
        self.completion.update(ego)
        self.timeout.update(ego)
        for criterion, failure in (
            (self.in_route, "Agent deviated from the route"),
            (self.blocked, "Agent got blocked"),
        ):
            event = criterion.update(ego)
            if event:
                new.append(event)
                self.failure = failure
        if self.timeout.timeout and not self.failure:
            self.failure = "Agent timed out"
        self.events += new
        return new

    def record(
        self, route_id: str, scenario: str, duration_game: float, duration_system: float, save_name: str = ""
    ) -> dict:
        """statistics_manager.py ``RouteRecord.to_json`` of the finished route."""
        infractions = {key: [] for key in INFRACTION_KEYS}
        for event in self.events:
            infractions[event.key].append(event.message)
        if self.timeout.timeout:
            infractions["route_timeout"].append("Route timeout.")
        penalty = float(np.prod([PENALTY[e.key] for e in self.events if e.key in PENALTY]))
        if self.outside.wrong:
            infractions["outside_route_lanes"].append(self.outside.message())
            penalty *= 1 - self.outside.percentage / 100
        score_route = self.completion.value
        n = sum(len(v) for v in infractions.values())
        status = (
            ("Completed" if n else "Perfect")
            if score_route >= 100
            else "Failed" + (f" - {self.failure}" if self.failure else "")
        )
        return {
            "index": -1,
            "route_id": route_id,
            "scenario_name": scenario,
            "weather_id": 0,
            "save_name": save_name,
            "town_name": "synthetic",
            "status": status,
            "num_infractions": n,
            "infractions": infractions,
            "scores": {
                "score_route": round(score_route, 6),
                "score_penalty": round(penalty, 6),
                "score_composed": round(max(score_route * penalty, 0.0), 6),
            },
            "meta": {
                "route_length": round(self.route.length, 3),
                "duration_game": round(duration_game, 3),
                "duration_system": round(duration_system, 3),
            },
        }
