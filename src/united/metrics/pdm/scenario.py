"""PDMScenario: what the PDM scorer needs about one scene (the navsim metric cache), in the current
rear-axle frame, and how it is built from a ``united.data.schema.Clip``."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import shapely

from ...data.geometry import relative_pose, rotate_vectors, transform_boxes, transform_points, transform_yaw
from ...data.schema import AGENT_CLASSES, Clip, Frame, SchemaError
from .common import DT, HISTORY_S, STATE_DIM, STATIC_CLASSES, initial_state
from .common import StateIndex as S
from .geometry import ego_coords

LANE_LAYERS = ("lane", "lane_connector")
V1_STEPS = 51  # v1.1 observation covers 0..5 s (TTC looks 0.9 s past the 4 s horizon)
# Fallback without roadblock ids: a lane polygon is on the route when the route centerline runs through at
# least this fraction of its diameter (a crossing connector is cut only briefly).
ROUTE_COVER_FRACTION = 0.5
# A lane polygon's own centerline is one whose points at these fractions of its length all lie inside it
# (the schema pairs polygons and centerlines by geometry only; crossing connectors share at most one point).
OWN_CENTERLINE_AT = (0.25, 0.5, 0.75)
_STATIC_LABELS = np.array([c in STATIC_CLASSES for c in AGENT_CLASSES])


@dataclass
class Tracks:
    """Ground-truth objects on the 0.1 s grid; NaN boxes where a track is absent."""

    tokens: list[str]  # (M,)
    boxes: np.ndarray  # (S, M, 5) x, y, yaw, length, width
    speed: np.ndarray  # (S, M) m/s; 0 for static objects
    is_agent: np.ndarray  # (M,) bool, nuPlan AGENT_TYPES
    reversing: np.ndarray | None = None  # (M,) bool, velocity against the heading at t=0 (PDM forecast flips it)
    labels: np.ndarray | None = None  # (M,) AGENT_CLASSES index (PDM-Closed's per-class object caps)

    @classmethod
    def empty(cls, steps: int = V1_STEPS) -> Tracks:
        return cls([], np.zeros((steps, 0, 5)), np.zeros((steps, 0)), np.zeros((0,), bool))


@dataclass
class PDMScenario:
    token: str
    ego: np.ndarray  # (11,) initial state at the origin (rear axle)
    tracks: Tracks
    polygons: dict[str, list[np.ndarray]]  # POLYGON_LAYERS -> [(K, 2)] in the current frame
    route_lanes: list[np.ndarray]  # on-route lane / lane-connector polygons
    centerline: np.ndarray  # (P, 2) route centerline
    human_trajectory: np.ndarray  # (8, 3) logged future poses
    human_history: np.ndarray = field(default_factory=lambda: np.zeros((0, STATE_DIM)))  # (H, 11) at 0.1 s
    red_lights: list[np.ndarray] = field(default_factory=list)  # red on-route lane connectors
    red_light_active: np.ndarray = field(default_factory=lambda: np.zeros((V1_STEPS, 0), bool))  # (S, R)
    speed_limit: float = float("nan")  # m/s of the starting lane (navsim _get_starting_lane), NaN unknown
    timestamp: float = 0.0
    notes: tuple[str, ...] = ()

    def __post_init__(self):
        if len(self.centerline) < 2:
            raise SchemaError(f"scene {self.token}: 'map.route' needs >= 2 points for the PDM centerline")
        if self.human_trajectory.shape != (8, 3):
            raise SchemaError(
                f"scene {self.token}: 'ego_future.poses' has shape {self.human_trajectory.shape}, expected (8, 3)"
            )

    @classmethod
    def from_clip(cls, clip: Clip) -> PDMScenario:
        cur = clip.current
        frames = [cur, *clip.future]
        times = np.array([f.timestamp - cur.timestamp for f in frames])
        if np.any(np.diff(times) <= 0):
            raise SchemaError(f"scene {cur.token}: future frame timestamps are not increasing")
        grid = np.arange(V1_STEPS) * DT
        centerline = np.asarray(cur.map.route, np.float64).reshape(-1, 3)[:, :2]
        if len(centerline) < 2:
            raise SchemaError(f"scene {cur.token}: 'map.route' needs >= 2 points for the PDM centerline")
        lanes = [p for layer in LANE_LAYERS for p in cur.map.polygons.get(layer, [])]
        own = [
            c
            for layer in LANE_LAYERS
            for c in _own_centerlines(cur.map.polygons.get(layer, []), cur.map, cur.map.polygon_ids.get(layer))
        ]
        route_lanes = [p for p, c in zip(lanes, own) if _lane_on_route(p, c, cur.map, centerline)]
        red, active = _red_lights(frames, times, grid, centerline)
        speed_limit = _starting_lane_speed_limit(lanes, own, cur.map, centerline)
        notes = []
        if np.isnan(speed_limit):
            notes.append("no speed limit for the starting lane: PDM-Closed targets the 15 m/s fallback")
        if times[-1] < grid[-1] - 1e-6:
            notes.append(f"tracks end at {times[-1]:.1f} s (navsim v1 caches 5 s)")
        return cls(
            token=cur.token,
            ego=initial_state(cur.ego.velocity, cur.ego.acceleration),
            tracks=_interpolate_tracks(frames, times, grid),
            polygons={k: [np.asarray(p, np.float64) for p in v] for k, v in cur.map.polygons.items()},
            route_lanes=route_lanes,
            centerline=centerline,
            human_trajectory=np.asarray(cur.ego_future.poses, np.float64),
            human_history=_human_history(clip),
            red_lights=red,
            red_light_active=active,
            speed_limit=speed_limit,
            timestamp=cur.timestamp,
            notes=tuple(notes),
        )


def _by_roadblock(mp) -> bool:
    return bool(len(mp.route_roadblock_ids)) and len(mp.centerline_roadblock_ids) == len(mp.centerlines) > 0


def _own_centerlines(polygons: list[np.ndarray], mp, ids: np.ndarray | None = None) -> list[int]:
    """Index of each polygon's own centerline (-1: none): the centerline with the polygon's map id where the layer
    carries ids (MapData.polygon_ids), else by geometry (OWN_CENTERLINE_AT)."""
    if ids is not None:
        index = {int(c): k for k, c in enumerate(mp.centerline_ids)}
        return [index.get(int(i), -1) for i in ids]
    if not polygons or not mp.centerlines:
        return [-1] * len(polygons)
    lines = np.array([shapely.LineString(np.asarray(c, np.float64)[:, :2]) for c in mp.centerlines], dtype=object)
    probes = np.stack([shapely.line_interpolate_point(lines, f, normalized=True) for f in OWN_CENTERLINE_AT], 1)
    tree = shapely.STRtree([shapely.Polygon(np.asarray(p, np.float64)) for p in polygons])  # rings differ in length
    pts, polys = tree.query(probes.reshape(-1), predicate="within")
    hits = np.zeros((len(lines) * len(OWN_CENTERLINE_AT), len(polygons)), bool)
    hits[pts, polys] = True
    inside = hits.reshape(len(lines), len(OWN_CENTERLINE_AT), len(polygons)).all(1)  # (C, P)
    return [int(np.argmax(inside[:, k])) if inside[:, k].any() else -1 for k in range(len(polygons))]


def _lane_on_route(polygon: np.ndarray, own: int, mp, centerline: np.ndarray) -> bool:
    """navsim: every lane of an on-route roadblock; without roadblock ids, the route centerline's cover."""
    if _by_roadblock(mp):
        return own >= 0 and int(mp.centerline_roadblock_ids[own]) in set(mp.route_roadblock_ids.tolist())
    return _on_route(polygon, centerline)


def _starting_lane_speed_limit(polygons: list[np.ndarray], own: list[int], mp, centerline: np.ndarray) -> float:
    """Speed limit of navsim's starting lane: among the on-route lanes under the rear axle the one whose nearest
    centerline point heads closest to the ego; else the on-route lane nearest the ego footprint."""
    if len(mp.centerline_speed_limits) != len(mp.centerlines):
        return float("nan")
    lanes = [(p, c) for p, c in zip(polygons, own) if c >= 0 and _lane_on_route(p, c, mp, centerline)]
    if not lanes:
        return float("nan")
    origin = shapely.Point(0.0, 0.0)
    under = [c for p, c in lanes if shapely.Polygon(p).intersects(origin)]
    if under:
        errors = []
        for c in under:
            line = np.asarray(mp.centerlines[c], np.float64)[:, :2]
            k = int(np.argmin(np.linalg.norm(line, axis=-1)))
            seg = line[min(k, len(line) - 2) : min(k, len(line) - 2) + 2]
            errors.append(abs(np.angle(np.exp(1j * np.arctan2(*(seg[1] - seg[0])[::-1])))))
        return float(mp.centerline_speed_limits[under[int(np.argmin(errors))]])
    coords = ego_coords(np.zeros(STATE_DIM))  # the footprint at the origin
    foot, centre = shapely.Polygon(coords[:4]), shapely.Point(*coords[4])
    for p, c in lanes:  # navsim: the first lane containing the centre, else the nearest one
        if shapely.Polygon(p).contains(centre):
            return float(mp.centerline_speed_limits[c])
    return float(mp.centerline_speed_limits[min(lanes, key=lambda pc: shapely.Polygon(pc[0]).distance(foot))[1]])


def _on_route(polygon: np.ndarray, centerline: np.ndarray) -> bool:
    inside = shapely.intersection(shapely.LineString(centerline), shapely.Polygon(polygon)).length
    extent = np.linalg.norm(polygon[:, None] - polygon[None], axis=-1).max()  # polygon diameter
    return inside >= ROUTE_COVER_FRACTION * extent


def _to_current(frame: Frame, cur: Frame) -> np.ndarray:
    return relative_pose(frame.ego.ego2global, cur.ego.ego2global)


def _interpolate_tracks(frames: list[Frame], times: np.ndarray, grid: np.ndarray) -> Tracks:
    """Linear interpolation of the 2 Hz tracks to the grid (heading unwrapped). Official quirk kept:
    a track seen once is inserted unchanged at every step; tracks are absent outside their interval."""
    samples: dict[int, list] = {}
    for t, f in zip(times, frames):
        m = _to_current(f, frames[0])
        boxes, vel = transform_boxes(f.agents.boxes, m), rotate_vectors(f.agents.velocities, m)
        for i, tid in enumerate(f.agents.track_ids):
            row = [
                t,
                boxes[i, 0],
                boxes[i, 1],
                boxes[i, 6],
                boxes[i, 3],
                boxes[i, 4],
                np.hypot(*vel[i]),
                abs(np.angle(np.exp(1j * (boxes[i, 6] - np.arctan2(vel[i, 1], vel[i, 0]))))) >= np.pi / 2,
            ]
            samples.setdefault(int(tid), []).append((row, int(f.agents.labels[i])))
    if not samples:
        return Tracks.empty(len(grid))
    ids = sorted(samples)
    boxes = np.full((len(grid), len(ids), 5), np.nan)
    speed = np.zeros((len(grid), len(ids)))
    is_agent, reversing = np.zeros(len(ids), bool), np.zeros(len(ids), bool)
    labels = np.array([samples[tid][-1][1] for tid in ids], np.int64)
    for j, tid in enumerate(ids):
        rows = np.array([r for r, _ in samples[tid]], np.float64)  # (K, 8)
        is_agent[j] = not _STATIC_LABELS[samples[tid][-1][1]]
        reversing[j] = rows[0, 0] == 0.0 and bool(rows[0, 7])
        if len(rows) == 1:
            boxes[:, j], speed[:, j] = rows[0, 1:6], rows[0, 6]
            continue
        rows[:, 3] = np.unwrap(rows[:, 3])
        seen = (grid >= rows[0, 0] - 1e-6) & (grid <= rows[-1, 0] + 1e-6)
        for c in range(5):
            boxes[seen, j, c] = np.interp(grid[seen], rows[:, 0], rows[:, c + 1])
        speed[seen, j] = np.interp(grid[seen], rows[:, 0], rows[:, 6])
    speed[:, ~is_agent] = 0.0  # static objects do not keep a velocity
    return Tracks([str(i) for i in ids], boxes, speed, is_agent, reversing, labels)


def _red_lights(
    frames: list[Frame], times: np.ndarray, grid: np.ndarray, centerline: np.ndarray
) -> tuple[list[np.ndarray], np.ndarray]:
    """On-route red lane connectors of every 2 Hz frame, active from that frame until the next one (on route by
    the current frame's roadblocks)."""
    # MapData carries the corrected route only: navsim main's scoring observation takes the red lights by the raw
    # route (MetricCacheProcessor._load_route_dicts), its PDM-Closed by the corrected one; they differ only where
    # the correction adds or cuts a red connector's roadblock.
    cur_map = frames[0].map
    polys, owner = [], []
    for k, f in enumerate(frames):
        m = _to_current(f, frames[0])
        ids = f.map.polygon_ids.get("red_light")
        for k_red, p in enumerate(f.map.polygons.get("red_light", [])):
            p_cur = transform_points(np.asarray(p, np.float64), m)
            own = _own_centerlines([p_cur], cur_map, None if ids is None else ids[k_red : k_red + 1])[0]
            if _lane_on_route(p_cur, own, cur_map, centerline):
                polys.append(p_cur)
                owner.append(k)
    frame_of_step = np.clip(np.searchsorted(times, grid + 1e-6, side="right") - 1, 0, len(frames) - 1)
    active = frame_of_step[:, None] == np.asarray(owner, np.int64)[None, :]  # (S, R)
    return polys, active.reshape(len(grid), len(polys))


def _human_history(clip: Clip) -> np.ndarray:
    """(H, 11) logged ego states from -1.5 s at 0.1 s (``arange(start, end, 0.1)[:-1]`` as navsim)."""
    if not clip.history:
        return np.zeros((0, STATE_DIM))
    cur = clip.current
    knots = []
    for f in [*clip.history, cur]:
        m = _to_current(f, cur)
        knots.append(
            [f.timestamp - cur.timestamp, m[0, 3], m[1, 3], transform_yaw(0.0, m), *f.ego.velocity, *f.ego.acceleration]
        )
    knots = np.array(knots)
    knots[:, 3] = np.unwrap(knots[:, 3])
    t = np.arange(max(-HISTORY_S, knots[0, 0]), 0.0, DT)[:-1]
    cols = [S.X, S.Y, S.HEADING, S.VELOCITY_X, S.VELOCITY_Y, S.ACCELERATION_X, S.ACCELERATION_Y]
    out = np.zeros((len(t), STATE_DIM))
    for c, col in enumerate(cols):
        out[:, col] = np.interp(t, knots[:, 0], knots[:, c + 1])
    return out  # yaw rate, yaw acceleration and steering 0, as ego_status_to_ego_state leaves them
