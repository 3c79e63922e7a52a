"""Procedural road network: a corridor of straight/curved roads and 4-way/T intersections.

The ego route is the corridor; every intersection gets stub roads on the arms the route does not take,
so the map looks like a network. Roads are two-way with ``n`` lanes per direction (inner lane first) and a speed
limit each. Lanes are grouped into roadblocks as nuPlan's lane groups are: the lanes of one road in one direction
form one roadblock, and the connectors of one junction movement (inbound arm -> exit arm) one roadblock connector.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from shapely.geometry import LineString, MultiLineString, Polygon
from shapely.ops import unary_union

from united.data.synthetic import polyline as pl

GREEN, YELLOW, RED = 0, 1, 2


@dataclass(frozen=True)
class RoadConfig:
    route_length: float = 320.0  # corridor length the ego can drive (m)
    lanes_per_direction: tuple[int, int] = (1, 3)
    lane_width: tuple[float, float] = (3.5, 3.9)  # wide enough that a tracked 2.3 m ego keeps ~0.5 m each side
    speed_limits: tuple[float, ...] = (8.33, 11.11, 13.89)  # 30 / 40 / 50 km/h, one drawn per road
    p_intersection: float = 0.5
    p_curve: float = 0.7  # share of non-junction pieces that are arcs (curves are where constant velocity fails)
    curve_radius: tuple[float, float] = (25.0, 60.0)
    curve_angle_deg: tuple[float, float] = (20.0, 90.0)
    p_t_junction: float = 0.35
    p_midblock_crosswalk: float = 0.5
    stub_length: float = 45.0
    green_s: float = 7.0
    yellow_s: float = 3.0
    all_red_s: float = 3.0  # long enough for a slow turn that entered at the end of green to clear


@dataclass
class Lane:
    id: int
    points: np.ndarray  # (P, 2) world centreline in driving direction
    width: float
    speed_limit: float  # m/s
    roadblock: int  # nuPlan lane group / lane group connector id
    successors: list[int] = field(default_factory=list)
    connector: bool = False
    light: tuple[int, int] | None = None  # (intersection, inbound arm) whose signal gates entering this connector

    def __post_init__(self) -> None:
        self.s = pl.cumulative_length(self.points)

    @property
    def length(self) -> float:
        return float(self.s[-1])


@dataclass
class Road:
    reference: np.ndarray  # (P, 2) centre (direction divider) polyline
    forward: list[int]  # lane ids along the reference, inner first
    backward: list[int]  # lane ids against the reference, inner first
    speed_limit: float  # m/s, both directions


@dataclass
class Crosswalk:
    polygon: np.ndarray  # (4, 2)
    walk: np.ndarray  # (2, 2) kerb-to-kerb walking line (sidewalk ends)


@dataclass
class Intersection:
    centre: np.ndarray
    polygon: np.ndarray  # (4, 2) square
    inbound_arms: list[int]  # arm indices with a signal phase each, in phase order
    phase_offset: float
    lights: dict[int, np.ndarray]  # inbound arm -> (3,) signal head x, y, facing yaw


@dataclass
class RoadNetwork:
    lanes: dict[int, Lane]
    roads: list[Road]
    intersections: list[Intersection]
    crosswalks: list[Crosswalk]
    lines: list[tuple[np.ndarray, int]]  # (P, 2) world polyline, MAP_CLASSES index
    paint: list[tuple[np.ndarray, str]]  # (P, 2) polyline, "solid" | "dashed" | "yellow" | "stop"
    drivable: list[np.ndarray]  # road strips and intersection squares
    route: list[int]  # ego lane ids, in order
    lanes_per_direction: int
    lane_width: float
    config: RoadConfig

    def light_state(self, lane: Lane, t: float) -> int:
        """GREEN / YELLOW / RED of the signal that gates entering ``lane`` (GREEN if unsignalled)."""
        return GREEN if lane.light is None else self.arm_state(*lane.light, t)

    def light_keys(self) -> list[tuple[int, int]]:
        """(intersection, inbound arm) of every signal head."""
        return [(j, a) for j, junction in enumerate(self.intersections) for a in junction.inbound_arms]

    def arm_state(self, junction_index: int, arm: int, t: float) -> int:
        """Signal of one inbound arm: each arm gets an exclusive green, then yellow, then all-red."""
        cfg = self.config
        junction = self.intersections[junction_index]
        period = cfg.green_s + cfg.yellow_s + cfg.all_red_s
        tau = (t + junction.phase_offset) % (period * len(junction.inbound_arms))
        if junction.inbound_arms[int(tau // period)] != arm:
            return RED
        local = tau % period
        return GREEN if local < cfg.green_s else YELLOW if local < cfg.green_s + cfg.yellow_s else RED


def _unit(yaw: float) -> np.ndarray:
    return np.array([np.cos(yaw), np.sin(yaw)])


class _Builder:
    """Grows the corridor piece by piece, rejecting pieces that would overlap earlier roads."""

    def __init__(self, rng: np.random.Generator, cfg: RoadConfig) -> None:
        self.rng, self.cfg = rng, cfg
        self.n = int(rng.integers(cfg.lanes_per_direction[0], cfg.lanes_per_direction[1] + 1))
        self.w = float(rng.uniform(*cfg.lane_width))
        self.half = self.n * self.w  # road half width (kerb to divider)
        self.junction_half = self.half + 5.0  # room for the crosswalk band inside the square
        self.roadblocks = 0  # ids handed out so far
        self.ego_lane = int(rng.integers(self.n))  # the ego keeps this lane index (no lane changes)
        self.lanes: dict[int, Lane] = {}
        self.roads: list[Road] = []
        self.intersections: list[Intersection] = []
        self.crosswalks: list[Crosswalk] = []
        self.footprints: list[Polygon] = []
        self.route_movements: list[tuple[int, int, int]] = []  # (junction, inbound arm, exit arm)
        self.arm_roads: dict[tuple[int, int], tuple[int, bool]] = {}  # (junction, arm) -> (road, starts there)
        self.corridor_roads: list[int] = []

    # ---------------------------------------------------------------- pieces
    def _free(self, shape: Polygon) -> bool:
        older = self.footprints[:-1]
        return not older or not shape.intersects(unary_union(older))

    def _footprint(self, ref: np.ndarray) -> Polygon:
        return LineString(ref).buffer(self.half + 4.0, cap_style="flat")

    def build(self) -> RoadNetwork:
        pos, yaw = np.zeros(2), 0.0
        pieces = [pl.straight(pos, yaw, 70.0)]
        self.footprints.append(self._footprint(pieces[0]))
        length = 70.0
        since_junction = 70.0
        while length < self.cfg.route_length:
            pos, yaw = pieces[-1][-1], float(pl.headings(pieces[-1])[-1])
            if since_junction > 30.0 and self.rng.random() < self.cfg.p_intersection:
                exit_pose = self._try_junction(pl.concat(pieces), pos, yaw)
                if exit_pose is not None:
                    pos, yaw = exit_pose
                    pieces = [pl.straight(pos, yaw, float(self.rng.uniform(30, 50)))]
                    self.footprints.append(self._footprint(pieces[0]))
                    since_junction = 0.0
                    length += 2 * self.junction_half + pl.cumulative_length(pieces[0])[-1]
                    continue
            piece = self._random_piece(pos, yaw)
            shape = self._footprint(piece)
            if not self._free(shape):
                piece = pl.straight(pos, yaw, 20.0)
                shape = self._footprint(piece)
                if not self._free(shape):
                    break
            pieces.append(piece)
            self.footprints.append(shape)
            step = pl.cumulative_length(piece)[-1]
            length += step
            since_junction += step
        self.corridor_roads.append(self._add_road(pl.concat(pieces), crosswalk_ok=True))
        return self._finish()

    def _random_piece(self, pos: np.ndarray, yaw: float) -> np.ndarray:
        if self.rng.random() >= self.cfg.p_curve:
            return pl.straight(pos, yaw, float(self.rng.uniform(25, 70)))
        radius = float(self.rng.uniform(*self.cfg.curve_radius))
        angle = float(self.rng.choice([-1, 1]) * np.radians(self.rng.uniform(*self.cfg.curve_angle_deg)))
        return pl.arc(pos, yaw, radius, angle)

    def _try_junction(self, incoming: np.ndarray, pos: np.ndarray, yaw: float) -> tuple[np.ndarray, float] | None:
        h = self.junction_half
        centre = pos + h * _unit(yaw)
        arms = [0, 1, 2, 3]  # outward yaw = yaw + arm * pi/2: 0 straight, 1 left, 2 back (incoming), 3 right
        if self.rng.random() < self.cfg.p_t_junction:
            arms.remove(int(self.rng.choice([0, 1, 3])))
        exits = [a for a in arms if a != 2]
        allowed = [a for a in exits if self._turn_allowed(2, a, self.ego_lane)]
        if not allowed:
            return None
        exit_arm = int(self.rng.choice(allowed))
        ends = {a: centre + h * _unit(yaw + a * np.pi / 2) for a in arms}
        stubs = {a: pl.straight(ends[a], yaw + a * np.pi / 2, self.cfg.stub_length) for a in exits if a != exit_arm}
        square = Polygon(centre + h * np.sqrt(2) * np.stack([_unit(yaw + np.pi / 4 + k * np.pi / 2) for k in range(4)]))
        shape = unary_union(
            [
                square,
                *[self._footprint(s) for s in stubs.values()],
                self._footprint(pl.straight(ends[exit_arm], yaw + exit_arm * np.pi / 2, 30.0)),
            ]
        )
        if not self._free(shape):
            return None
        j = len(self.intersections)
        self.corridor_roads.append(self._add_road(incoming, crosswalk_ok=True))
        self.arm_roads[(j, 2)] = (self.corridor_roads[-1], False)
        for a, ref in stubs.items():
            self.arm_roads[(j, a)] = (self._add_road(ref, crosswalk_ok=False), True)
        self.arm_roads[(j, exit_arm)] = (len(self.roads), True)  # the next corridor road starts here
        self.footprints.append(shape)
        lights = {}
        for a in arms:
            u = _unit(yaw + a * np.pi / 2)
            n_u = np.array([-u[1], u[0]])
            head = centre - u * h + n_u * (self.half + 1.5)  # far side, right of the inbound driver
            lights[a] = np.array([*head, np.arctan2(u[1], u[0])])
        inbound = list(self.rng.permutation(arms))
        period = self.cfg.green_s + self.cfg.yellow_s + self.cfg.all_red_s
        self.intersections.append(
            Intersection(
                centre,
                np.asarray(square.exterior.coords)[:4],
                [int(a) for a in inbound],
                float(self.rng.uniform(0, period * len(arms))),
                lights,
            )
        )
        self.route_movements.append((j, 2, exit_arm))
        return ends[exit_arm], yaw + exit_arm * np.pi / 2

    def _turn_allowed(self, inbound: int, outbound: int, lane: int) -> bool:
        """Left turns only from the inner lane, right turns only from the outer one, so that the movements
        of one arm (green together) never cross each other."""
        turn = (outbound - inbound) % 4  # 2: straight, 3: left, 1: right (arms counted anticlockwise)
        return turn == 2 or (turn == 3 and lane == 0) or (turn == 1 and lane == self.n - 1)

    # ---------------------------------------------------------------- lanes
    def _new_lane(self, points: np.ndarray, speed_limit: float, roadblock: int, **kw) -> int:
        lane_id = len(self.lanes)
        self.lanes[lane_id] = Lane(lane_id, points, self.w, speed_limit, roadblock, **kw)
        return lane_id

    def _new_roadblock(self) -> int:
        self.roadblocks += 1
        return self.roadblocks - 1

    def _add_road(self, ref: np.ndarray, crosswalk_ok: bool) -> int:
        speed = float(self.rng.choice(self.cfg.speed_limits))
        fwd_block, bwd_block = self._new_roadblock(), self._new_roadblock()
        fwd = [self._new_lane(pl.offset(ref, -(i + 0.5) * self.w), speed, fwd_block) for i in range(self.n)]
        bwd = [self._new_lane(pl.offset(ref, (i + 0.5) * self.w)[::-1].copy(), speed, bwd_block) for i in range(self.n)]
        self.roads.append(Road(ref, fwd, bwd, speed))
        if crosswalk_ok and self.rng.random() < self.cfg.p_midblock_crosswalk:
            s = pl.cumulative_length(ref)
            if s[-1] > 60.0:
                x, y, yaw = pl.pose_at(ref, s, float(self.rng.uniform(0.35, 0.65) * s[-1]))
                self._add_crosswalk(np.array([x, y]), yaw)
        return len(self.roads) - 1

    def _add_crosswalk(self, centre: np.ndarray, road_yaw: float) -> None:
        along, across = _unit(road_yaw), _unit(road_yaw + np.pi / 2)
        corners = [
            centre + sa * 1.5 * along + sc * self.half * across for sa, sc in ((1, 1), (-1, 1), (-1, -1), (1, -1))
        ]
        walk = np.stack([centre - (self.half + 1.5) * across, centre + (self.half + 1.5) * across])
        self.crosswalks.append(Crosswalk(np.stack(corners), walk))

    def _arm_lanes(self, j: int, arm: int) -> tuple[list[int], list[int]]:
        """(inbound, outbound) lane ids at an arm, inner first."""
        road_id, starts_here = self.arm_roads[(j, arm)]
        road = self.roads[road_id]
        return (road.backward, road.forward) if starts_here else (road.forward, road.backward)

    def _connect(self) -> dict[tuple[int, int, int, int], int]:
        """Connectors lane i -> lane i for every movement of every junction (one roadblock connector per movement,
        limited to the slower of the two roads); returns their ids."""
        connectors = {}
        for j, junction in enumerate(self.intersections):
            arms = junction.inbound_arms
            for a in arms:
                inbound, _ = self._arm_lanes(j, a)
                for b in arms:
                    if b == a:
                        continue
                    _, outbound = self._arm_lanes(j, b)
                    block = None
                    for i, (src, dst) in enumerate(zip(inbound, outbound)):
                        if not self._turn_allowed(a, b, i):
                            continue
                        block = self._new_roadblock() if block is None else block
                        p, q = self.lanes[src].points, self.lanes[dst].points
                        yaw0, yaw1 = pl.headings(p)[-1], pl.headings(q)[0]
                        speed = min(self.lanes[src].speed_limit, self.lanes[dst].speed_limit)
                        cid = self._new_lane(
                            pl.bezier(p[-1], yaw0, q[0], yaw1),
                            speed,
                            block,
                            connector=True,
                            light=(j, a),
                            successors=[dst],
                        )
                        self.lanes[src].successors.append(cid)
                        connectors[(j, a, b, i)] = cid
        return connectors

    def _finish(self) -> RoadNetwork:
        connectors = self._connect()
        lane_index = self.ego_lane
        route = [self.roads[self.corridor_roads[0]].forward[lane_index]]
        for k, (j, a, b) in enumerate(self.route_movements):
            route += [connectors[(j, a, b, lane_index)], self.roads[self.corridor_roads[k + 1]].forward[lane_index]]
        lines, paint, drivable = self._markings()
        return RoadNetwork(
            self.lanes,
            self.roads,
            self.intersections,
            self.crosswalks,
            lines,
            paint,
            drivable,
            route,
            self.n,
            self.w,
            self.cfg,
        )

    # ---------------------------------------------------------------- markings
    def _markings(self) -> tuple[list, list, list]:
        divider, crossing, boundary = 0, 1, 2  # MAP_CLASSES indices
        lines, paint, drivable = [], [], []
        for road in self.roads:
            ref = road.reference
            lines.append((ref, divider))
            paint.append((ref, "yellow"))
            for k in range(1, self.n):
                for side in (1, -1):
                    lines.append((pl.offset(ref, side * k * self.w), divider))
                    paint.append((lines[-1][0], "dashed"))
            for side in (1, -1):
                lines.append((pl.offset(ref, side * self.half), boundary))
                paint.append((lines[-1][0], "solid"))
            drivable.append(pl.strip_polygon(ref, self.half, self.half))
        for j, junction in enumerate(self.intersections):
            drivable.append(junction.polygon)
            for seg in self._junction_boundary(j):
                lines.append((np.asarray(seg.coords), boundary))
                paint.append((lines[-1][0], "solid"))
            for a in junction.inbound_arms:
                inbound, _ = self._arm_lanes(j, a)
                ends = np.stack([self.lanes[i].points[-1] for i in inbound])
                yaw = pl.headings(self.lanes[inbound[0]].points)[-1]
                across = _unit(yaw + np.pi / 2) * self.w / 2
                paint.append((np.stack([ends[0] + across, ends[-1] - across]), "stop"))
                u = _unit(yaw)
                self._add_crosswalk(junction.centre - u * (self.half + 2.5), yaw)
        for cw in self.crosswalks:
            lines.append((np.concatenate([cw.polygon, cw.polygon[:1]]), crossing))
        return lines, paint, drivable

    def _junction_boundary(self, j: int) -> list[LineString]:
        junction = self.intersections[j]
        ring = LineString(np.concatenate([junction.polygon, junction.polygon[:1]]))
        openings = []
        for a in junction.inbound_arms:
            road_id, starts_here = self.arm_roads[(j, a)]
            mouth = self.roads[road_id].reference[0 if starts_here else -1]
            u = (mouth - junction.centre) / np.linalg.norm(mouth - junction.centre)
            side = np.array([-u[1], u[0]]) * (self.half - 0.05)
            openings.append(LineString([mouth - side, mouth + side]).buffer(0.05))
        rest = ring.difference(unary_union(openings))
        return list(rest.geoms) if isinstance(rest, MultiLineString) else [rest]


def build_network(rng: np.random.Generator, cfg: RoadConfig = RoadConfig()) -> RoadNetwork:
    return _Builder(rng, cfg).build()
