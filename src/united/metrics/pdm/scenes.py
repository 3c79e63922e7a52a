"""Hand-built scenes in the scene schema (a straight multi-lane road), for tests and benchmarks of the
PDM scorer: every quantity is known in closed form, so expected sub-scores can be reasoned out."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...data.geometry import pose_matrix, transform_points, wrap_angle
from ...data.schema import (
    AGENT_CLASSES,
    AGENT_FUTURE_STEPS,
    EGO_FUTURE_STEPS,
    PATH_POINTS,
    SPEED_STEPS,
    Agents,
    Cameras,
    Clip,
    EgoFuture,
    EgoState,
    Frame,
    MapData,
)

LANE_WIDTH = 3.5


@dataclass
class AgentSpec:
    """An object moving at constant velocity in the world frame (= the current ego frame)."""

    track_id: int
    x: float
    y: float
    vx: float = 0.0
    vy: float = 0.0
    label: str = "car"
    length: float = 4.5
    width: float = 1.9
    yaw: float | None = None  # defaults to the velocity direction (0 when stopped)
    frames: tuple[int, ...] | None = None  # frame indices (0 = current) where it is observed; None = all

    def box(self, t: float) -> np.ndarray:
        yaw = self.yaw if self.yaw is not None else (np.arctan2(self.vy, self.vx) if self.vx or self.vy else 0.0)
        return np.array([self.x + self.vx * t, self.y + self.vy * t, 0.8, self.length, self.width, 1.6, yaw])


@dataclass
class RoadSpec:
    """Lanes along +x: lane k is centred at y = k * LANE_WIDTH (the ego drives in lane 0). The lanes of one
    segment form a roadblock (all on the route); ``oncoming`` lanes drive along -x in a roadblock off the route."""

    lanes: tuple[int, ...] = (0, 1)
    oncoming: tuple[int, ...] = ()
    speed_limit: float = float("nan")  # m/s of every lane, NaN unknown
    x_range: tuple[float, float] = (-40.0, 160.0)
    segment: float = 200.0  # lane polygons are cut into pieces of this length
    intersection: tuple[float, float] | None = None  # x interval covered by an intersection polygon
    red_light: tuple[float, float] | None = None  # x interval of a red lane connector in lane 0
    route_lane: int = 0
    route_offset: float = 0.0  # lateral shift of the route centerline from the centre of its lane


def _rect(x0: float, x1: float, y0: float, y1: float) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], np.float64)


@dataclass
class LanePiece:
    """One lane polygon of the road with its centerline (in driving direction) and roadblock."""

    polygon: np.ndarray
    centerline: np.ndarray
    roadblock: int
    lane: int


def lane_pieces(road: RoadSpec) -> list[LanePiece]:
    """Lane pieces (forward, oncoming, then the red-light connector); roadblock 100 + segment (forward),
    200 + segment (oncoming), 300 (the connector)."""
    x0, x1 = road.x_range
    cuts = np.append(np.arange(x0, x1, road.segment), x1)
    pieces = []
    for lanes, base, sign in ((road.lanes, 100, 1), (road.oncoming, 200, -1)):
        for k in lanes:
            for s, (a, b) in enumerate(zip(cuts[:-1], cuts[1:])):
                xs = np.linspace(a, b, max(int(round(b - a)), 1) + 1)[::sign]
                line = np.stack([xs, np.full(len(xs), k * LANE_WIDTH)], -1)
                pieces.append(LanePiece(_rect(a, b, (k - 0.5) * LANE_WIDTH, (k + 0.5) * LANE_WIDTH), line, base + s, k))
    if road.red_light:  # the red connector of the route lane, in an on-route roadblock connector (300)
        a, b = road.red_light
        xs = np.linspace(a, b, max(int(round(b - a)), 1) + 1)
        y = road.route_lane * LANE_WIDTH
        pieces.append(
            LanePiece(
                _rect(a, b, y - LANE_WIDTH / 2, y + LANE_WIDTH / 2),
                np.stack([xs, np.full(len(xs), y)], -1),
                300,
                road.route_lane,
            )
        )
    return pieces


def road_polygons(road: RoadSpec) -> dict[str, list[np.ndarray]]:
    """World-frame polygons of the road (drivable area, lane pieces in ``lane_pieces`` order, intersection,
    red light)."""
    lo, hi = min(road.lanes + road.oncoming) - 0.5, max(road.lanes + road.oncoming) + 0.5
    x0, x1 = road.x_range
    polys = {
        "drivable_area": [_rect(x0, x1, lo * LANE_WIDTH, hi * LANE_WIDTH)],
        "lane": [p.polygon for p in lane_pieces(road) if p.roadblock < 300],
    }
    if road.intersection:
        polys["intersection"] = [_rect(*road.intersection, lo * LANE_WIDTH, hi * LANE_WIDTH)]
    if road.red_light:
        half = LANE_WIDTH / 2
        polys["red_light"] = [
            _rect(*road.red_light, road.route_lane * LANE_WIDTH - half, road.route_lane * LANE_WIDTH + half)
        ]
        polys["lane_connector"] = list(polys["red_light"])
    return polys


def _polygon_ids(pieces: list[LanePiece]) -> dict[str, np.ndarray]:
    """Centerline id (= piece index) of each lane / connector polygon, in ``road_polygons`` order."""
    lanes = [k for k, p in enumerate(pieces) if p.roadblock < 300]
    connectors = [k for k, p in enumerate(pieces) if p.roadblock == 300]
    return {
        "lane": np.array(lanes, np.int64),
        "lane_connector": np.array(connectors, np.int64),
        "red_light": np.array(connectors, np.int64),
    }


def _frame(
    index: int,
    t: float,
    start_time: float,
    ego_pose: np.ndarray,
    ego_speed: float,
    agents: list[AgentSpec],
    road: RoadSpec,
    human: np.ndarray,
    token: str,
) -> Frame:
    ego2global = pose_matrix(*ego_pose)
    world2ego = np.linalg.inv(ego2global)
    seen = [a for a in agents if a.frames is None or index in a.frames]
    boxes = np.array([a.box(t) for a in seen]).reshape(-1, 7)
    boxes[:, :3] = transform_points(boxes[:, :3], world2ego)
    boxes[:, 6] = wrap_angle(boxes[:, 6] - ego_pose[2])
    n = len(seen)
    velocities = np.array([[a.vx, a.vy] for a in seen]).reshape(n, 2) @ world2ego[:2, :2].T
    ag = Agents(
        boxes=boxes.astype(np.float32),
        velocities=velocities.astype(np.float32),
        labels=np.array([AGENT_CLASSES.index(a.label) for a in seen], np.int64),
        track_ids=np.array([a.track_id for a in seen], np.int64),
        future=np.zeros((n, AGENT_FUTURE_STEPS, 2), np.float32),
        future_valid=np.zeros((n, AGENT_FUTURE_STEPS), bool),
    )
    x0, x1 = road.x_range
    route_x = np.arange(x0, x1 + 1e-6, 1.0)
    route = np.stack([route_x, np.full(len(route_x), road.route_lane * LANE_WIDTH + road.route_offset)], -1)
    pieces = lane_pieces(road)
    mp = MapData(
        polygons={k: [transform_points(p, world2ego) for p in v] for k, v in road_polygons(road).items()},
        route=np.concatenate([transform_points(route, world2ego), np.zeros((len(route), 1))], -1),
        centerlines=[transform_points(p.centerline, world2ego) for p in pieces],
        centerline_ids=np.arange(len(pieces), dtype=np.int64),
        centerline_roadblock_ids=np.array([p.roadblock for p in pieces], np.int64),
        centerline_speed_limits=np.full(len(pieces), road.speed_limit, np.float32),
        route_roadblock_ids=np.unique([p.roadblock for p in pieces if p.roadblock // 100 != 2]).astype(np.int64),
        polygon_ids=_polygon_ids(pieces),
    )
    cams = Cameras(names=(), intrinsics=np.zeros((0, 3, 3)), cam2ego=np.zeros((0, 4, 4)), image_size=(0, 0))
    future = EgoFuture(
        poses=human,
        valid=np.ones(EGO_FUTURE_STEPS, bool),
        path=np.zeros((PATH_POINTS, 2)),
        path_valid=np.zeros(PATH_POINTS, bool),
        speed=np.zeros(SPEED_STEPS),
        speed_valid=np.zeros(SPEED_STEPS, bool),
    )
    ego = EgoState(ego2global=ego2global, velocity=np.array([ego_speed, 0.0]), acceleration=np.zeros(2))
    return Frame(
        token=f"{token}_{index}" if index else token,
        scene="hand",
        index=index,
        timestamp=start_time + t,
        cameras=cams,
        ego=ego,
        agents=ag,
        map=mp,
        ego_future=future,
    )


def straight_clip(
    ego_speed: float = 10.0,
    agents: list[AgentSpec] = (),
    road: RoadSpec = RoadSpec(),
    human: np.ndarray | None = None,
    num_future: int = 10,
    num_history: int = 3,
    token: str = "scene",
    start_time: float = 0.0,
) -> Clip:
    """A clip whose logged ego drives at ``ego_speed`` along lane 0 (or follows ``human``, (8, 3) poses);
    the world frame is the current ego frame, history frames extrapolate the speed backwards."""
    t_pose = np.arange(1, EGO_FUTURE_STEPS + 1) * 0.5
    if human is None:
        human = np.stack([ego_speed * t_pose, np.zeros(EGO_FUTURE_STEPS), np.zeros(EGO_FUTURE_STEPS)], -1)
    human = np.asarray(human, np.float64)
    knots = np.concatenate([np.zeros((1, 3)), human])
    knots_t = np.concatenate([[0.0], t_pose])

    def ego_at(t: float) -> np.ndarray:
        if t < 0:
            return np.array([ego_speed * t, 0.0, 0.0])
        return np.array([np.interp(t, knots_t, knots[:, c]) for c in range(3)])

    def frame(k: int) -> Frame:
        return _frame(k, 0.5 * k, start_time, ego_at(0.5 * k), ego_speed, list(agents), road, human, token)

    return Clip(
        history=[frame(-k) for k in range(num_history, 0, -1)],
        current=frame(0),
        future=[frame(k) for k in range(1, num_future + 1)],
    )
