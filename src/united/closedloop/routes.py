"""Closed-loop routes of the synthetic world: one per scene of a split, its world rebuilt from the scene's seed.

A route starts where the generated scene starts (after the expert's warm-up that settles the traffic) and runs
along the ego's corridor for at most ``length`` metres, stopping ``END_MARGIN`` before the corridor's dead end.
Its geometry is sampled every metre, as the leaderboard interpolates a CARLA route (1 m hops), each point with the
RoadOption CARLA's GlobalRoutePlanner gives it: LANEFOLLOW on roads, and on a junction's connector STRAIGHT where its
heading turns by less than 35 degrees (``_turn_decision``'s threshold), LEFT or RIGHT otherwise."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from united.closedloop.route_planner import LANEFOLLOW, LEFT, RIGHT, STRAIGHT, RoutePlanner, downsample_route
from united.data.geometry import wrap_angle
from united.data.synthetic import polyline as pl
from united.data.synthetic.storage import make_splits, scene_name, scene_seeds
from united.data.synthetic.world import EGO_REAR_TO_CENTRE, World, WorldConfig

END_MARGIN = 25.0  # metres kept before the corridor's end: traffic beyond it has left the map
WARMUP_S = 2.0  # as united.data.synthetic.world.simulate: the recorded scenes start after it
TURN_THRESHOLD = np.radians(35.0)  # GlobalRoutePlanner._turn_decision: below it a junction crossing is STRAIGHT


@dataclass(frozen=True)
class RouteSpec:
    """Which world to build: scene ``index`` of the world generated with ``dataset_seed``."""

    index: int
    dataset_seed: int
    length: float

    @property
    def scene(self) -> str:
        return scene_name(self.index)

    @property
    def route_id(self) -> str:
        """The leaderboard's record id (``united.metrics.bench2drive.route_id`` reads the number)."""
        return f"RouteScenario_{self.index}_rep0"


@dataclass
class Route:
    """The route every metre from the ego's start (box centre) to its target, world frame."""

    points: np.ndarray  # (R, 2)
    yaw: np.ndarray  # (R,)
    accum: np.ndarray  # (R,) metres from the start
    speed_limit: np.ndarray  # (R,) m/s of the lane under each point
    options: np.ndarray  # (R,) CARLA RoadOption of each point

    @property
    def length(self) -> float:
        return float(self.accum[-1])

    def planner(self) -> RoutePlanner:
        """The agent's route planner over the key points the leaderboard gives it (``downsample_route``)."""
        ids = downsample_route(self.points, self.options.tolist())
        return RoutePlanner(self.points[ids], self.options[ids].tolist())

    @property
    def forward(self) -> np.ndarray:
        return np.stack([np.cos(self.yaw), np.sin(self.yaw)], -1)


def synthetic_routes(scenes: int, seed: int, split: str, n: int | None, length: float) -> list[RouteSpec]:
    """The first ``n`` (all when None) scenes of ``split`` of the ``scenes``-scene world generated with ``seed``."""
    splits = make_splits(scenes, seed)
    if split not in splits:
        raise ValueError(f"routes.split={split!r}: the synthetic world has splits {sorted(splits)}")
    names = splits[split][:n] if n is not None else splits[split]
    if not names:
        raise ValueError(f"routes: split {split!r} of a {scenes}-scene world has no scene (routes.scenes too small)")
    if length < 10:
        raise ValueError(f"routes.length={length}: a route needs at least 10 m")
    return [RouteSpec(int(name.split("_")[1]), seed, float(length)) for name in names]


def build_route(spec: RouteSpec) -> tuple[World, Route]:
    """The scene's world after the warm-up, and its route from the ego's current position."""
    world = World(scene_seeds(spec.dataset_seed, spec.index)[0], WorldConfig())
    for _ in range(int(round(WARMUP_S / 0.1))):
        world.step()
    start = float(world.fleet.s[0]) + EGO_REAR_TO_CENTRE
    end = min(start + spec.length, float(world.route_s[-1]) - END_MARGIN)
    if end - start < 10:
        raise ValueError(f"scene {spec.scene}: its corridor leaves {end - start:.1f} m for a route (need 10)")
    s = np.append(np.arange(start, end, 1.0), end)
    pose = pl.pose_at(world.route_points, world.route_s, s)
    net = world.network
    lane_start = np.cumsum([0.0] + [net.lanes[i].length for i in net.route])
    lane = np.clip(np.searchsorted(lane_start, s, side="right") - 1, 0, len(net.route) - 1)
    lanes = [net.lanes[net.route[k]] for k in lane]
    limits = np.array([lane.speed_limit for lane in lanes])
    options = np.array([_road_option(lane) for lane in lanes])
    return world, Route(pose[:, :2], pose[:, 2], s - start, limits, options)


def _road_option(lane) -> int:
    if not lane.connector:
        return LANEFOLLOW
    start, end = np.diff(lane.points[:2], axis=0)[0], np.diff(lane.points[-2:], axis=0)[0]
    turn = float(wrap_angle(np.arctan2(end[1], end[0]) - np.arctan2(start[1], start[0])))
    return STRAIGHT if abs(turn) < TURN_THRESHOLD else LEFT if turn > 0 else RIGHT
