"""Snapshots of a simulated scene -> schema Frames in each frame's own ego frame, cropped to the ranges."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from united.data.geometry import pose_matrix, rotate_vectors, transform_boxes, transform_points, wrap_angle
from united.data.schema import (
    AGENT_FUTURE_STEPS,
    EGO_FUTURE_STEPS,
    PATH_POINTS,
    PATH_SPACING_M,
    POLYGON_LAYERS,
    SPEED_STEPS,
    Agents,
    Cameras,
    Command,
    EgoFuture,
    EgoState,
    Frame,
    MapData,
)
from united.data.synthetic import polyline as pl
from united.data.synthetic.roads import RoadNetwork
from united.data.synthetic.world import Snapshot, World

Range = tuple[float, float, float, float]  # x_min, x_max, y_min, y_max in the ego frame


@dataclass(frozen=True)
class Ranges:
    map: Range = (-30.0, 30.0, -15.0, 15.0)  # vector map lines (the map task's targets)
    agents: Range = (-50.0, 50.0, -50.0, 50.0)  # perception range (agent centres)
    # polygons, centerlines and route, for the planning metrics (each lane polygon keeps its centerline, as the
    # NAVSIM loader queries both over one region)
    planning: Range = (-60.0, 60.0, -60.0, 60.0)
    command_lookahead: float = 20.0  # NAVSIM: route point 20 m ahead, +-2 m lateral threshold
    command_lateral: float = 2.0


def _inside(xy: np.ndarray, r: Range) -> np.ndarray:
    return (xy[..., 0] >= r[0]) & (xy[..., 0] <= r[1]) & (xy[..., 1] >= r[2]) & (xy[..., 1] <= r[3])


def _bounds(points: np.ndarray) -> tuple[np.ndarray, float]:
    lo, hi = points.min(0), points.max(0)
    return (lo + hi) / 2, float(np.linalg.norm(hi - lo) / 2)


def _nearby(items: list, bounds: list[tuple[np.ndarray, float]], centre: np.ndarray, r: Range) -> list:
    """Items whose bounding circle can reach the (rotated) range around ``centre``: a cheap pre-filter."""
    reach = float(np.hypot(max(abs(r[0]), abs(r[1])), max(abs(r[2]), abs(r[3]))))
    return [it for it, (c, rad) in zip(items, bounds) if np.linalg.norm(c - centre) <= reach + rad]


def _parts(geoms: np.ndarray, n: int, r: Range, keep) -> list[list[np.ndarray]]:
    """Clip shapely geometries to the range at once; per input the (P, 2) coordinates of its kept parts."""
    parts, owner = shapely.get_parts(shapely.clip_by_rect(geoms, r[0], r[2], r[1], r[3]), return_index=True)
    ok = keep(parts)
    parts, owner = parts[ok], owner[ok]
    rings = shapely.get_exterior_ring(parts) if len(parts) and shapely.get_type_id(parts[0]) == 3 else parts
    coords, part = shapely.get_coordinates(rings, return_index=True)
    pieces = np.split(coords.astype(np.float32), np.flatnonzero(np.diff(part)) + 1) if len(coords) else []
    out: list[list[np.ndarray]] = [[] for _ in range(n)]
    for o, piece in zip(owner, pieces):
        out[o].append(piece)
    return out


def _ragged_geoms(arrays: list[np.ndarray], make) -> np.ndarray:
    return make(np.concatenate(arrays), indices=np.repeat(np.arange(len(arrays)), [len(a) for a in arrays]))


def _clip_lines(lines: list[np.ndarray], r: Range) -> list[list[np.ndarray]]:
    if not lines:
        return []
    geoms = _ragged_geoms(lines, shapely.linestrings)
    return _parts(geoms, len(lines), r, lambda g: (shapely.get_type_id(g) == 1) & (shapely.length(g) > 1e-3))


def _clip_polygons(polys: list[np.ndarray], r: Range) -> list[list[np.ndarray]]:
    """Closed-ring outputs lose their repeated last vertex, as the schema stores polygons open."""
    if not polys:
        return []
    closed = [np.concatenate([p, p[:1]]) for p in polys]
    geoms = shapely.buffer(shapely.polygons(_ragged_geoms(closed, shapely.linearrings)), 0)
    return [
        [q[:-1] for q in parts]
        for parts in _parts(geoms, len(polys), r, lambda g: (shapely.get_type_id(g) == 3) & (shapely.area(g) > 1e-3))
    ]


class SceneGroundTruth:
    """Turns the logged snapshots of one World into Frames (futures come from the later snapshots)."""

    def __init__(self, world: World, snaps: list[Snapshot], scene: str, ranges: Ranges = Ranges()) -> None:
        self.net: RoadNetwork = world.network
        self.snaps, self.scene, self.ranges = snaps, scene, ranges
        self.route_points, self.route_s = world.route_points, world.route_s
        self.route_blocks = list(dict.fromkeys(self.net.lanes[i].roadblock for i in self.net.route))
        half = self.net.lanes_per_direction * self.net.lane_width
        self.lane_polys = {
            i: pl.strip_polygon(lane.points, lane.width / 2, lane.width / 2) for i, lane in self.net.lanes.items()
        }
        self.static_polys = {
            "drivable_area": [pl.strip_polygon(r.reference, half, half) for r in self.net.roads]
            + [j.polygon for j in self.net.intersections],
            "intersection": [j.polygon for j in self.net.intersections],
            "crosswalk": [c.polygon for c in self.net.crosswalks],
        }
        self.bounds = {
            "lines": [_bounds(l) for l, _ in self.net.lines],
            "lanes": [_bounds(lane.points) for lane in self.net.lanes.values()],
            **{k: [_bounds(p) for p in v] for k, v in self.static_polys.items()},
        }

    def frame(self, i: int, cameras: Cameras) -> Frame:
        snap = self.snaps[i]
        ego2global = pose_matrix(*snap.ego_pose)
        to_ego = pl.inverse_pose_matrix(snap.ego_pose)
        return Frame(
            token=f"{self.scene}_{i:03d}",
            scene=self.scene,
            index=i,
            timestamp=float(snap.time),
            cameras=cameras,
            ego=EgoState(
                ego2global,
                snap.ego_velocity.astype(np.float32),
                snap.ego_acceleration.astype(np.float32),
                self._command(snap, to_ego),
            ),
            agents=self._agents(i, to_ego),
            map=self._map(snap, to_ego),
            ego_future=self._ego_future(i, to_ego),
        )

    # ---------------------------------------------------------------- agents
    def _agents(self, i: int, to_ego: np.ndarray) -> Agents:
        snap = self.snaps[i]
        boxes = transform_boxes(snap.boxes, to_ego) if len(snap.boxes) else np.zeros((0, 7))
        keep = _inside(boxes[:, :2], self.ranges.agents)
        future = np.zeros((keep.sum(), AGENT_FUTURE_STEPS, 2))
        valid = np.zeros((keep.sum(), AGENT_FUTURE_STEPS), bool)
        ids = snap.track_ids[keep]
        for k in range(AGENT_FUTURE_STEPS):
            if i + k + 1 >= len(self.snaps):
                break
            later = self.snaps[i + k + 1]
            pos = {int(t): n for n, t in enumerate(later.track_ids)}
            rows = [(a, pos[int(t)]) for a, t in enumerate(ids) if int(t) in pos]
            if rows:
                a_idx, l_idx = map(np.array, zip(*rows))
                future[a_idx, k] = transform_points(later.boxes[l_idx, :2], to_ego)
                valid[a_idx, k] = True
        return Agents(
            boxes[keep].astype(np.float32),
            rotate_vectors(snap.velocities[keep], to_ego).astype(np.float32),
            snap.labels[keep],
            ids,
            future.astype(np.float32),
            valid,
        )

    # ---------------------------------------------------------------- ego
    def _ego_future(self, i: int, to_ego: np.ndarray) -> EgoFuture:
        poses = np.zeros((EGO_FUTURE_STEPS, 3))
        valid = np.zeros(EGO_FUTURE_STEPS, bool)
        for k in range(EGO_FUTURE_STEPS):
            if i + k + 1 < len(self.snaps):
                x, y, yaw = self.snaps[i + k + 1].ego_pose
                poses[k] = [
                    *transform_points(np.array([[x, y]]), to_ego)[0],
                    wrap_angle(yaw - self.snaps[i].ego_pose[2]),
                ]
                valid[k] = True
        speeds = [
            np.linalg.norm(self.snaps[i + k + 1].ego_velocity) if i + k + 1 < len(self.snaps) else 0.0
            for k in range(SPEED_STEPS)
        ]
        # The expert drives exactly on the route centreline, so the driven path is the route ahead.
        s = self.snaps[i].ego_route_s + PATH_SPACING_M * np.arange(1, PATH_POINTS + 1)
        path = transform_points(pl.pose_at(self.route_points, self.route_s, s)[:, :2], to_ego)
        return EgoFuture(
            poses.astype(np.float32),
            valid,
            path.astype(np.float32),
            s <= self.route_s[-1],
            np.asarray(speeds, np.float32),
            np.arange(SPEED_STEPS) + i + 1 < len(self.snaps),
        )

    def _command(self, snap: Snapshot, to_ego: np.ndarray) -> Command:
        s = snap.ego_route_s + self.ranges.command_lookahead
        if s > self.route_s[-1]:
            return Command.UNKNOWN
        y = transform_points(pl.pose_at(self.route_points, self.route_s, s)[None, :2], to_ego)[0, 1]
        lat = self.ranges.command_lateral
        return Command.LEFT if y > lat else Command.RIGHT if y < -lat else Command.STRAIGHT

    # ---------------------------------------------------------------- map
    def _map(self, snap: Snapshot, to_ego: np.ndarray) -> MapData:
        r_map, r_plan = self.ranges.map, self.ranges.planning
        ego_xy = snap.ego_pose[:2]
        lanes = _nearby(list(self.net.lanes.values()), self.bounds["lanes"], ego_xy, r_plan)
        near_lines = _nearby(self.net.lines, self.bounds["lines"], ego_xy, r_map)
        clipped = _clip_lines([transform_points(line, to_ego) for line, _ in near_lines], r_map)
        lines = [part for parts in clipped for part in parts]
        labels = [label for (_, label), parts in zip(near_lines, clipped) for _ in parts]
        clipped = _clip_lines([transform_points(lane.points, to_ego) for lane in lanes], r_plan)
        # a lane cut into several pieces by the crop keeps its longest one
        centerlines = [max(parts, key=lambda p: pl.cumulative_length(p)[-1]) for parts in clipped if parts]
        kept = [lane for lane, parts in zip(lanes, clipped) if parts]
        ids = [lane.id for lane in kept]
        present = set(ids)
        successors = {i: [s for s in self.net.lanes[i].successors if s in present] for i in ids}
        polygons = {layer: [] for layer in POLYGON_LAYERS}
        for layer, polys in self.static_polys.items():
            polys = _nearby(polys, self.bounds[layer], ego_xy, r_plan)
            polygons[layer] = [
                p for parts in _clip_polygons([transform_points(q, to_ego) for q in polys], r_plan) for p in parts
            ]
        red = set(snap.red_lanes.tolist())
        clipped = _clip_polygons([transform_points(self.lane_polys[lane.id], to_ego) for lane in lanes], r_plan)
        polygon_ids = {layer: [] for layer in ("lane", "lane_connector", "red_light")}  # lane id = centerline id
        for lane, parts in zip(lanes, clipped):
            for layer in ("lane_connector" if lane.connector else "lane", *(("red_light",) if lane.id in red else ())):
                polygons[layer] += parts
                polygon_ids[layer] += [lane.id] * len(parts)
        # as the NAVSIM loader: the route's roadblocks in order, on route = every lane of one of them
        on_route = [lane.id for lane in kept if lane.roadblock in self.route_blocks]
        return MapData(
            lines,
            np.asarray(labels, np.int64),
            centerlines,
            np.asarray(ids, np.int64),
            successors,
            polygons,
            self._route(snap, to_ego),
            np.asarray(sorted(on_route), np.int64),
            centerline_roadblock_ids=np.asarray([lane.roadblock for lane in kept], np.int64),
            centerline_speed_limits=np.asarray([lane.speed_limit for lane in kept], np.float32),
            route_roadblock_ids=np.asarray(self.route_blocks, np.int64),
            polygon_ids={k: np.asarray(v, np.int64) for k, v in polygon_ids.items()},
        )

    def _route(self, snap: Snapshot, to_ego: np.ndarray) -> np.ndarray:
        reach = max(abs(v) for v in self.ranges.planning)
        s = np.arange(max(0.0, snap.ego_route_s - reach), min(self.route_s[-1], snap.ego_route_s + reach), 1.0)
        pose = pl.pose_at(self.route_points, self.route_s, s)
        xy = transform_points(pose[:, :2], to_ego)
        keep = _inside(xy, self.ranges.planning)
        return np.concatenate([xy, wrap_angle(pose[:, 2:3] - snap.ego_pose[2])], 1)[keep].astype(np.float32)
