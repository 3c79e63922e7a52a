"""Frame -> the padded per-task target arrays of the batch contract (current frame only).

* Agents: kept when their box centre lies inside ``perception_range`` (x_min, x_max, y_min, y_max in the
  ego frame, bounds inclusive).
* Map: every element is clipped to ``bev_range`` with shapely and each piece inside is resampled to
  ``num_points`` points evenly spaced by arc length (MapTR's fixed_num = 20). Ped crossings are clipped as
  polygons and stay closed rings (the clipped ring runs along the range border), counter-clockwise,
  first point == last point; lines keep their direction.
* More agents / map elements than ``max_agents`` / ``max_map``: the farthest from the ego origin are dropped
  and counted (``TargetBuilder.dropped``), logged at the 1st, 10th, 100th, ... affected frame. We truncate
  rather than raise because one crowded frame should not stop a training run; the count makes it visible.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
import shapely
from shapely.geometry import LineString, MultiLineString, Point, Polygon, box
from shapely.geometry.polygon import orient

from united.data.geometry import resample_polyline
from united.data.schema import MAP_CLASSES, Agents, Frame, MapData

log = logging.getLogger(__name__)

PED_CROSSING = MAP_CLASSES.index("ped_crossing")
MAP_POINTS = 20


def check_range(rng: tuple[float, float, float, float], option: str) -> tuple[float, float, float, float]:
    """Validate an (x_min, x_max, y_min, y_max) range, naming the option on error."""
    if len(rng) != 4 or not (rng[0] < rng[1] and rng[2] < rng[3]):
        raise ValueError(f"{option} must be (x_min, x_max, y_min, y_max) with min < max, got {tuple(rng)}")
    return tuple(float(v) for v in rng)


def in_range(xy: np.ndarray, rng: tuple[float, float, float, float]) -> np.ndarray:
    """(N,) bool: the (N, 2) points lie inside the range (bounds inclusive)."""
    x, y = xy[:, 0], xy[:, 1]
    return (x >= rng[0]) & (x <= rng[1]) & (y >= rng[2]) & (y <= rng[3])


def keep_nearest(distance: np.ndarray, limit: int) -> np.ndarray:
    """Indices of the ``limit`` smallest distances, in their original order."""
    if len(distance) <= limit:
        return np.arange(len(distance))
    return np.sort(np.argsort(distance, kind="stable")[:limit])


def pad(values: np.ndarray, size: int, fill, dtype) -> np.ndarray:
    """(n, ...) -> (size, ...) of ``dtype``, rows n.. filled with ``fill``."""
    out = np.full((size, *np.shape(values)[1:]), fill, dtype)
    out[: len(values)] = values
    return out


def agent_targets(agents: Agents, perception_range, max_agents: int) -> tuple[dict[str, np.ndarray], int]:
    """Padded agent arrays of the agents inside the perception range, and how many were dropped by the cap."""
    inside = agents.select(in_range(agents.boxes[:, :2], perception_range))
    kept = inside.select(keep_nearest(np.linalg.norm(inside.boxes[:, :2], axis=1), max_agents))
    out = {
        "gt_boxes": pad(kept.boxes, max_agents, 0, np.float32),
        "gt_velocity": pad(kept.velocities, max_agents, 0, np.float32),
        "gt_labels": pad(kept.labels, max_agents, -1, np.int64),
        "gt_track_ids": pad(kept.track_ids, max_agents, -1, np.int64),
        "gt_attributes": pad([] if kept.attributes is None else kept.attributes, max_agents, -1, np.int64),
        "gt_agent_mask": np.arange(max_agents) < len(kept),
        "gt_agent_future": pad(kept.future, max_agents, 0, np.float32),
        "gt_agent_future_mask": pad(kept.future_valid, max_agents, False, bool),
    }
    return out, len(inside) - len(kept)


def _flat(geometry) -> np.ndarray:
    """All simple (non-multi, non-collection) parts of a shapely result."""
    parts = shapely.get_parts(geometry)
    while any(p.geom_type.startswith("Multi") or p.geom_type == "GeometryCollection" for p in parts):
        parts = shapely.get_parts(parts)
    return parts


def _line_pieces(line: LineString, region: Polygon) -> list[np.ndarray]:
    parts = [p for p in _flat(line.intersection(region)) if p.geom_type == "LineString" and p.length > 0]
    if len(parts) > 1:  # rejoin pieces that only touch (directed: keep the driving direction)
        parts = _flat(shapely.line_merge(MultiLineString(parts), directed=True))
    return [np.asarray(p.coords) for p in parts]


def _ring_pieces(polygon: Polygon, region: Polygon) -> list[np.ndarray]:
    parts = _flat(shapely.make_valid(polygon).intersection(region))
    return [np.asarray(orient(p, 1.0).exterior.coords) for p in parts if p.geom_type == "Polygon" and p.area > 0]


def clip_element(points: np.ndarray, closed: bool, region: Polygon, num_points: int) -> list[np.ndarray]:
    """Clip one map element to ``region``; each piece inside -> (num_points, 2) resampled polyline.
    A closed element with no area (fewer than 3 distinct points) is clipped as a line."""
    pts = np.asarray(points, np.float64)[:, :2]
    if len(pts) < 2:
        return [np.repeat(pts, num_points, 0)] if len(pts) and region.covers(Point(pts[0])) else []
    polygon = Polygon(pts) if closed and len(pts) >= 3 else None
    if polygon is not None and polygon.area > 0:
        pieces = _ring_pieces(polygon, region)
    else:
        pieces = _line_pieces(LineString(pts), region)
    return [resample_polyline(p[:, :2], num_points) for p in pieces]


def map_targets(
    map_data: MapData, bev_range, max_map: int, num_points: int = MAP_POINTS
) -> tuple[dict[str, np.ndarray], int]:
    """Padded map arrays (elements clipped to the BEV range and resampled), and how many the cap dropped."""
    region = box(bev_range[0], bev_range[2], bev_range[1], bev_range[3])
    elements, labels = [], []
    for line, label in zip(map_data.lines if map_data.available else [], map_data.line_labels):
        for piece in clip_element(line, int(label) == PED_CROSSING, region, num_points):
            elements.append(piece)
            labels.append(int(label))
    distance = np.array([np.linalg.norm(e, axis=1).min() for e in elements])
    keep = keep_nearest(distance, max_map)
    points = np.stack([elements[i] for i in keep]) if len(keep) else np.zeros((0, num_points, 2))
    out = {
        "gt_map_points": pad(points, max_map, 0, np.float32),
        "gt_map_labels": pad(np.asarray(labels, np.int64)[keep], max_map, -1, np.int64),
        "gt_map_mask": np.arange(max_map) < len(keep),
    }
    return out, len(elements) - len(keep)


def ego_targets(frame: Frame) -> dict[str, np.ndarray]:
    """Planning targets, command and ego status (vx, vy, ax, ay) of the current frame."""
    fut, ego = frame.ego_future, frame.ego
    return {
        "gt_plan": fut.poses.astype(np.float32),
        "gt_plan_mask": fut.valid.astype(bool),
        "gt_path": fut.path.astype(np.float32),
        "gt_path_mask": fut.path_valid.astype(bool),
        "gt_speed": fut.speed.astype(np.float32),
        "gt_speed_mask": fut.speed_valid.astype(bool),
        "command": np.int64(ego.command),
        "ego_status": np.concatenate([ego.velocity, ego.acceleration]).astype(np.float32),
    }


@dataclass
class TargetBuilder:
    """All targets of a current frame; counts what the ``max_agents`` / ``max_map`` caps dropped."""

    bev_range: tuple[float, float, float, float]
    perception_range: tuple[float, float, float, float]
    max_agents: int
    max_map: int
    num_map_points: int = MAP_POINTS
    dropped: dict[str, int] = field(default_factory=lambda: {"max_agents": 0, "max_map": 0})
    frames_over: dict[str, int] = field(default_factory=lambda: {"max_agents": 0, "max_map": 0})

    def __post_init__(self) -> None:
        self.bev_range = check_range(self.bev_range, "bev_range")
        self.perception_range = check_range(self.perception_range, "perception_range")
        for option in ("max_agents", "max_map"):
            if getattr(self, option) < 1:
                raise ValueError(f"{option} must be >= 1, got {getattr(self, option)}")

    def __call__(self, frame: Frame) -> dict[str, np.ndarray]:
        agents, n_agents = agent_targets(frame.agents, self.perception_range, self.max_agents)
        map_arrays, n_map = map_targets(frame.map, self.bev_range, self.max_map, self.num_map_points)
        self._count("max_agents", n_agents, frame)
        self._count("max_map", n_map, frame)
        return {**agents, **map_arrays, **ego_targets(frame)}

    def _count(self, option: str, n_dropped: int, frame: Frame) -> None:
        if n_dropped == 0:
            return
        self.dropped[option] += n_dropped
        self.frames_over[option] += 1
        frames = self.frames_over[option]
        if np.log10(frames).is_integer():
            log.warning(
                "frame %s exceeds %s=%d (dropped the %d farthest); %d frames / %d elements so far",
                frame.token,
                option,
                getattr(self, option),
                n_dropped,
                frames,
                self.dropped[option],
            )
