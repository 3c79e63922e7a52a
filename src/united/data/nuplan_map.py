"""nuPlan map GeoPackage reader written after nuplan-devkit (no devkit dependency): sqlite3, shapely, pyproj.

Layout (as ``GPKGMapsDB``, nuplan/database/maps_db/gpkg_mapsdb.py): ``$NUPLAN_MAPS_ROOT/<location>/<version>/map.gpkg``,
the version of each location read from ``$NUPLAN_MAPS_ROOT/nuplan-maps-v1.0.json`` (``{location: {"version"}}``, the
map version navsim passes to ``get_maps_api``) when that file exists.

Layers and columns, as ``NuPlanMap`` (nuplan/common/maps/nuplan_map/) reads them:

* ``lanes_polygons`` LANE: ``fid`` = lane id, ``lane_group_fid`` = its roadblock, ``speed_limit_mps``;
  ``lane_connectors`` LANE_CONNECTOR: ``fid``, ``exit_lane_fid`` (the lane it leaves), ``entry_lane_fid`` (the lane
  it enters), ``lane_group_connector_fid`` (its roadblock connector), ``speed_limit_mps``;
  ``gen_lane_connectors_scaled_width_polygons``: the connector surfaces by ``lane_connector_fid``;
  ``baseline_paths``: centrelines by ``lane_fid`` or ``lane_connector_fid``; ``boundaries``;
* ``lane_groups_polygons`` ROADBLOCK, ``lane_group_connectors`` ROADBLOCK_CONNECTOR, ``intersections``,
  ``crosswalks``, ``carpark_areas``. (``walkways`` and ``stop_polygons`` are not read: nothing here uses them.)

Coordinates: the geometries are stored in the CRS of their layer (``gpkg_geometry_columns.srs_id`` ->
``gpkg_spatial_ref_sys``, geographic on the nuPlan maps) and, as ``GPKGMapsDB.load_vector_layer`` does with
``to_crs``, reprojected to the CRS in the ``meta`` table's row ``key = 'projectedCoordSystem'`` (the location's UTM
zone), the frame of the ego poses.

Per frame, in the SE(2) ego frame navsim uses (``convert_absolute_to_relative_*_array``):

* polygons: ``drivable_area`` = the layers of PDM's drivable map (``PDMDrivableMap.from_simulation``: roadblocks,
  their lanes and lane connectors, intersections, car parks), ``lane``, ``lane_connector``, ``intersection``,
  ``crosswalk``, ``carpark``, ``red_light`` (connectors red in the frame's ``traffic_lights``);
* centrelines with their roadblock ids and speed limits; on-route = every lane of a route roadblock
  (``_load_route_dicts`` of navsim's PDM planner and metric cache);
* ``route_roadblock_ids``: the frame's ``roadblock_ids`` after PDM-Closed's route correction (``route_roadblock_
  correction``, navsim pdm_planner/utils/route_utils.py, identical in v1.1 and main), which
  ``PDMClosedPlanner.compute_planner_trajectory`` applies at its first iteration, i.e. once per metric-cache scene,
  to the de-duplicated scene route at the rear axle; its on-route lanes are the metric cache's ``route_lane_ids``.
  The roadblock graph is the devkit's: a roadblock's outgoing / incoming edges are the ``lane_group_connectors``
  whose ``from_lane_group_fid`` / ``to_lane_group_fid`` it is, a connector's are its ``to`` / ``from`` lane group;
* ``route``: PDM-Closed's centreline (``AbstractPDMPlanner._get_discrete_centerline``): from the starting lane,
  Dijkstra over the on-route lanes (lane links: ``lane_connectors`` ``exit_lane_fid`` -> connector ->
  ``entry_lane_fid``) to the last of the next 30 route roadblocks, the baselines concatenated whole.

Vector-map GT (our choice; nuPlan has no MapTR GT): road_boundary = rings of the drivable union; lane_divider =
``boundaries`` lines whose midpoint is more than 0.5 m inside it; ped_crossing = crosswalk rings.
"""

from __future__ import annotations

import json
import sqlite3
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyproj
import shapely
from shapely.geometry import Point, box
from shapely.ops import unary_union

from united.data.geometry import planar_pose, transform_points, wrap_angle
from united.data.schema import MAP_CLASSES, MapData
from united.data.sources import DEFAULT_BEV_RANGE, DataError, crop_lines, local_polygons

MAPS_VERSION = "nuplan-maps-v1.0"
META_TABLE, META_KEY = "meta", "projectedCoordSystem"
# NuPlanMap._vector_layer_mapping (+ its lane-connector polygon layer), by the role each has here
LAYERS = {
    "lane": "lanes_polygons",
    "lane_connector": "lane_connectors",
    "lane_connector_polygon": "gen_lane_connectors_scaled_width_polygons",
    "baseline_path": "baseline_paths",
    "boundary": "boundaries",
    "crosswalk": "crosswalks",
    "roadblock": "lane_groups_polygons",
    "roadblock_connector": "lane_group_connectors",
    "intersection": "intersections",
    "carpark": "carpark_areas",
}
# GeoPackage blob header: "GP", version, flags; flags bits 1-3 give the envelope size.
_ENVELOPE_BYTES = {0: 0, 1: 32, 2: 48, 3: 48, 4: 64}
DIVIDER_INSET_M = 0.5
QUERY_RADIUS_M = 100.0  # PDM's map_radius (a square patch, as get_proximal_map_objects)
ROUTE_SEARCH_DEPTH = 30  # _get_discrete_centerline's search_depth (roadblocks ahead)
# route_roadblock_correction / get_current_roadblock_candidates defaults
BACKWARD_DEPTH, FORWARD_DEPTH = 15, 30  # roadblock BFS depths
CANDIDATE_RADIUS_M = 1.0  # square patch around the rear axle
HEADING_ERROR_MAX, DISPLACEMENT_ERROR_MAX = np.pi / 4, 3.0  # a lane that fits the ego pose
LOOP_AREA_M2 = 1.0  # remove_route_loops: overlap of two route connectors that closes a loop


def parse_gpkg_geometry(blob: bytes, where: str):
    """Shapely geometry of a GeoPackage binary blob (header + envelope + WKB)."""
    blob = bytes(blob)
    if blob[:2] != b"GP":
        raise DataError(f"{where}: geometry blob does not start with the GeoPackage magic 'GP'")
    envelope = (blob[3] >> 1) & 0b111
    if envelope not in _ENVELOPE_BYTES:
        raise DataError(f"{where}: invalid GeoPackage envelope code {envelope}")
    return shapely.from_wkb(blob[8 + _ENVELOPE_BYTES[envelope] :])


class GeoPackage:
    """Read-only GeoPackage whose layers come back in the projected CRS of its ``meta`` table."""

    def __init__(self, path: Path):
        self.path = Path(path)
        if not self.path.is_file():
            raise DataError(f"{self.path}: map file not found")
        self.con = sqlite3.connect(f"file:{self.path}?mode=ro", uri=True)
        try:
            row = self.con.execute(f'SELECT value FROM "{META_TABLE}" WHERE key=?', (META_KEY,)).fetchone()
        except sqlite3.DatabaseError as e:
            raise DataError(f"{self.path}: cannot read table '{META_TABLE}' ({e})") from e
        if row is None:
            raise DataError(f"{self.path}: table '{META_TABLE}' has no key '{META_KEY}' (the projected CRS)")
        self.crs = _crs(row[0], f"{self.path}: {META_TABLE}.{META_KEY}")

    def close(self) -> None:
        self.con.close()

    def layer(self, name: str) -> list[dict]:
        """Rows of a layer as dicts; the geometry column is parsed into ``geometry``, in ``self.crs``."""
        where = f"{self.path}: layer '{name}'"
        try:
            geom = self.con.execute(
                "SELECT column_name, srs_id FROM gpkg_geometry_columns WHERE table_name=?", (name,)
            ).fetchone()
            if geom is None:
                raise DataError(f"{where} is not in gpkg_geometry_columns (not a nuPlan map GeoPackage?)")
            cur = self.con.execute(f'SELECT * FROM "{name}"')
            names = [d[0] for d in cur.description]
            rows = [dict(zip(names, r)) for r in cur.fetchall()]
            source = self._srs(geom[1], where)
        except sqlite3.DatabaseError as e:
            raise DataError(f"{where}: cannot read ({e})") from e
        geoms = np.array([parse_gpkg_geometry(r.pop(geom[0]), f"{where} fid {r.get('fid')}") for r in rows], object)
        if len(geoms) and not source.equals(self.crs):
            to = pyproj.Transformer.from_crs(source, self.crs, always_xy=True)  # geopandas' to_crs is always_xy
            geoms = shapely.transform(geoms, lambda xy: np.column_stack(to.transform(xy[:, 0], xy[:, 1])))
        for r, g in zip(rows, geoms):
            r["geometry"] = g
        return rows

    def _srs(self, srs_id: int, where: str) -> pyproj.CRS:
        row = self.con.execute(
            "SELECT organization, organization_coordsys_id, definition FROM gpkg_spatial_ref_sys WHERE srs_id=?",
            (srs_id,),
        ).fetchone()
        if row is None:
            raise DataError(f"{where}: srs_id {srs_id} is not in gpkg_spatial_ref_sys")
        org, code, definition = row
        spec = f"{org}:{code}" if str(org).upper() == "EPSG" else definition
        return _crs(spec, f"{where}: gpkg_spatial_ref_sys srs_id {srs_id}")


def _crs(spec: str, where: str) -> pyproj.CRS:
    try:
        return pyproj.CRS.from_user_input(spec)
    except pyproj.exceptions.CRSError as e:
        raise DataError(f"{where}: unknown coordinate system '{spec}' ({e})") from e


def find_gpkg(maps_root: Path, map_location: str) -> Path:
    """``<location>/<version>/map.gpkg``: the version from ``nuplan-maps-v1.0.json`` if present, else the only one."""
    maps_root = Path(maps_root)
    index = maps_root / f"{MAPS_VERSION}.json"
    if index.is_file():
        versions = json.loads(index.read_text())
        if map_location not in versions:
            raise DataError(f"{index}: no entry for map location '{map_location}'")
        return maps_root / map_location / str(versions[map_location]["version"]) / "map.gpkg"
    found = sorted(Path(maps_root, map_location).glob("*/map.gpkg"))
    if len(found) != 1:
        raise DataError(
            f"{maps_root}: expected one '{map_location}/<version>/map.gpkg' (NUPLAN_MAPS_ROOT layout) "
            f"or {index.name}, found {[str(p) for p in found]}"
        )
    return found[0]


def _int(value, where: str) -> int:
    try:
        return int(value)
    except (TypeError, ValueError) as e:
        raise DataError(f"{where}: expected an integer id, got {value!r}") from e


def _speed(value) -> float:
    """``speed_limit_mps`` as the devkit reads it: NaN or NULL -> unknown (NaN here)."""
    return float(value) if value is not None and value == value else float("nan")


@dataclass
class _Layer:
    ids: np.ndarray  # (K,) int64 id per geometry
    geoms: list
    tree: shapely.STRtree = field(init=False)

    def __post_init__(self):
        self.tree = shapely.STRtree(self.geoms)

    def near(self, region) -> list[int]:
        return sorted(self.tree.query(region, predicate="intersects").tolist())


def _layer(rows: list[dict], where: str, id_key: str = "fid") -> _Layer:
    return _Layer(
        np.asarray([_int(r[id_key], f"{where}.{id_key}") for r in rows], np.int64), [r["geometry"] for r in rows]
    )


def _headings(line: np.ndarray) -> np.ndarray:
    """Heading of each point towards its successor, the last repeating (devkit compute_linestring_heading)."""
    d = np.diff(line, axis=0)
    yaw = np.arctan2(d[:, 1], d[:, 0])
    return np.append(yaw, yaw[-1])


class NuplanMap:
    """One nuPlan map location, queried per frame into a MapData in that frame's SE(2) ego frame."""

    def __init__(self, gpkg: Path):
        self.path = Path(gpkg)
        pkg = GeoPackage(self.path)
        try:
            rows = {role: pkg.layer(name) for role, name in LAYERS.items()}
        finally:
            pkg.close()
        w = {role: f"{self.path}:{name}" for role, name in LAYERS.items()}
        self.lanes = _layer(rows["lane"], w["lane"])
        self.connectors = _layer(rows["lane_connector_polygon"], w["lane_connector_polygon"], "lane_connector_fid")
        self.roadblocks = _layer(rows["roadblock"], w["roadblock"])
        self.intersections = _layer(rows["intersection"], w["intersection"])
        self.carparks = _layer(rows["carpark"], w["carpark"])
        self.crosswalks = _layer(rows["crosswalk"], w["crosswalk"])
        self.boundaries = _layer(rows["boundary"], w["boundary"])
        self.drivable = [self.roadblocks, self.lanes, self.connectors, self.intersections, self.carparks]
        self.block_connectors = _layer(rows["roadblock_connector"], w["roadblock_connector"])
        self.connector_blocks = {int(i) for i in self.block_connectors.ids}
        self.block_ids = {int(i) for i in self.roadblocks.ids} | self.connector_blocks
        self.block_polygon = {
            int(i): g for layer in (self.roadblocks, self.block_connectors) for i, g in zip(layer.ids, layer.geoms)
        }
        self.incoming: dict[int, list[int]] = {}  # roadblock graph, edges in the layer's row order as the devkit
        self.outgoing: dict[int, list[int]] = {}
        for r in rows["roadblock_connector"]:
            where = w["roadblock_connector"]
            conn = _int(r["fid"], f"{where}.fid")
            src = _int(r["from_lane_group_fid"], f"{where}.from_lane_group_fid")
            dst = _int(r["to_lane_group_fid"], f"{where}.to_lane_group_fid")
            self.outgoing.setdefault(src, []).append(conn)
            self.incoming.setdefault(dst, []).append(conn)
            self.incoming[conn], self.outgoing[conn] = [src], [dst]
        self._searches: dict[tuple, list[int] | None] = {}  # BFS results: routes repeat from frame to frame
        self.baselines: dict[int, np.ndarray] = {}
        for r in rows["baseline_path"]:
            key = "lane_fid" if r.get("lane_fid") is not None else "lane_connector_fid"
            self.baselines[_int(r[key], f"{w['baseline_path']}.{key}")] = np.asarray(r["geometry"].coords)[:, :2]
        self.roadblock_of: dict[int, int] = {}
        self.speed_limit: dict[int, float] = {}
        self.successors: dict[int, list[int]] = {}
        for r in rows["lane"]:
            lane = _int(r["fid"], f"{w['lane']}.fid")
            self.roadblock_of[lane] = _int(r["lane_group_fid"], f"{w['lane']}.lane_group_fid")
            self.speed_limit[lane] = _speed(r.get("speed_limit_mps"))
        for r in rows["lane_connector"]:
            where = w["lane_connector"]
            conn = _int(r["fid"], f"{where}.fid")
            self.successors.setdefault(_int(r["exit_lane_fid"], f"{where}.exit_lane_fid"), []).append(conn)
            self.successors[conn] = [_int(r["entry_lane_fid"], f"{where}.entry_lane_fid")]
            self.roadblock_of[conn] = _int(r["lane_group_connector_fid"], f"{where}.lane_group_connector_fid")
            self.speed_limit[conn] = _speed(r.get("speed_limit_mps"))
        self.lanes_of: dict[int, list[int]] = {}
        for edge, block in self.roadblock_of.items():
            self.lanes_of.setdefault(block, []).append(edge)
        self.surface = {int(i): g for layer in (self.lanes, self.connectors) for i, g in zip(layer.ids, layer.geoms)}

    def query(
        self,
        ego2global: np.ndarray,
        roadblock_ids: list[str],
        red_connector_ids: list[int],
        bev_range=DEFAULT_BEV_RANGE,
        where: str = "",
    ) -> MapData:
        """MapData around ``ego2global`` (used as its SE(2) pose) with the frame's route and red connectors."""
        ego = planar_pose(ego2global)
        region = box(
            ego[0, 3] - QUERY_RADIUS_M,
            ego[1, 3] - QUERY_RADIUS_M,
            ego[0, 3] + QUERY_RADIUS_M,
            ego[1, 3] + QUERY_RADIUS_M,
        )
        road = unary_union([layer.geoms[i] for layer in self.drivable for i in layer.near(region)])
        lines, labels = self._vector_lines(road, region)
        lines, labels = crop_lines(lines, labels, ego, bev_range)
        lane_idx, conn_idx = self.lanes.near(region), self.connectors.near(region)
        ids = [int(self.lanes.ids[i]) for i in lane_idx] + [int(self.connectors.ids[i]) for i in conn_idx]
        ids = [i for i in ids if i in self.baselines]
        g2e = np.linalg.inv(ego)
        centerlines = [transform_points(self.baselines[i], g2e).astype(np.float32) for i in ids]
        route_blocks = self._route_blocks(roadblock_ids, where)
        if route_blocks:  # navsim filters out frames without a route; their neighbours keep the raw (empty) one
            route_blocks = self.correct_route(ego, route_blocks)
        on_route = set(route_blocks)
        red = set(red_connector_ids)
        polygons = {
            "drivable_area": local_polygons(list(getattr(road, "geoms", [road])), ego),
            "lane": local_polygons([self.lanes.geoms[i] for i in lane_idx], ego),
            "lane_connector": local_polygons([self.connectors.geoms[i] for i in conn_idx], ego),
            "intersection": local_polygons([self.intersections.geoms[i] for i in self.intersections.near(region)], ego),
            "crosswalk": local_polygons([self.crosswalks.geoms[i] for i in self.crosswalks.near(region)], ego),
            "red_light": local_polygons(
                [self.connectors.geoms[i] for i in conn_idx if int(self.connectors.ids[i]) in red], ego
            ),
            "carpark": local_polygons([self.carparks.geoms[i] for i in self.carparks.near(region)], ego),
        }
        polygon_ids = {  # the fids of the polygons above, in their order (local_polygons drops empty ones)
            "lane": [int(self.lanes.ids[i]) for i in lane_idx if not self.lanes.geoms[i].is_empty],
            "lane_connector": [int(self.connectors.ids[i]) for i in conn_idx if not self.connectors.geoms[i].is_empty],
            "red_light": [
                int(self.connectors.ids[i])
                for i in conn_idx
                if int(self.connectors.ids[i]) in red and not self.connectors.geoms[i].is_empty
            ],
        }
        route = self._route(ego, route_blocks)
        if len(route):
            route[:, :2] = transform_points(route[:, :2], g2e)
            route[:, 2] = wrap_angle(route[:, 2] - np.arctan2(ego[1, 0], ego[0, 0]))
        return MapData(
            lines=lines,
            line_labels=labels,
            centerlines=centerlines,
            centerline_ids=np.asarray(ids, np.int64),
            successors={i: self.successors.get(i, []) for i in ids},
            polygons=polygons,
            route=route.astype(np.float32),
            route_lane_ids=np.asarray(sorted(i for i in ids if self.roadblock_of.get(i) in on_route), np.int64),
            centerline_roadblock_ids=np.asarray([self.roadblock_of.get(i, -1) for i in ids], np.int64),
            centerline_speed_limits=np.asarray([self.speed_limit.get(i, np.nan) for i in ids], np.float32),
            route_roadblock_ids=np.asarray(route_blocks, np.int64),
            available=True,
            polygon_ids={k: np.asarray(v, np.int64) for k, v in polygon_ids.items()},
        )

    def _route_blocks(self, roadblock_ids: list[str], where: str) -> list[int]:
        """The frame's route roadblocks, repeats removed in order (navsim ``_load_route_dicts``)."""
        blocks = list(dict.fromkeys(_int(i, f"{where} field 'roadblock_ids'") for i in roadblock_ids))
        missing = [b for b in blocks if b not in self.block_ids]
        if missing:
            raise DataError(
                f"{where}: field 'roadblock_ids' has roadblock {missing[0]} that {self.path} does not "
                f"have in '{LAYERS['roadblock']}' or '{LAYERS['roadblock_connector']}'"
            )
        return blocks

    # ------------------------------------------------------------ route correction (global frame)
    def correct_route(self, ego: np.ndarray, route: list[int]) -> list[int]:
        """navsim ``route_roadblock_correction`` at the SE(2) rear-axle pose ``ego``: (1) an ego off the route gets
        the roadblocks from where it is to the route (backward search from the first route roadblock, else forward
        to one of the first three, replacing the route up to it), (2) unlinked consecutive roadblocks get the
        roadblocks between them, (3) the route is cut at the first connector overlapping an earlier one; then
        de-duplicated as ``_load_route_dicts``."""
        start, candidates = self._current_roadblock(ego, set(route))
        route = list(route)
        if start not in route:
            path = self._search(route[0], candidates, BACKWARD_DEPTH, forward=False)
            if path is not None:
                route = path[:-1] + route
            else:
                path = self._search(start, route[:3], FORWARD_DEPTH, forward=True)
                if path is not None:
                    route = path + route[route.index(path[-1]) + 1 :]
        repaired = []
        for a, b in zip(route, route[1:] + [None]):
            repaired.append(a)
            if b is not None and a not in self.incoming.get(b, []):
                path = self._search(a, [b], FORWARD_DEPTH, forward=True)
                repaired += path[1:-1] if path is not None else []  # empty when shorter than 3, as there
        return list(dict.fromkeys(self._cut_loop(repaired)))

    def _current_roadblock(self, ego: np.ndarray, on_route: set[int]) -> tuple[int, list[int]]:
        """``get_current_roadblock_candidates``: roadblocks and connectors within the patch around the rear axle
        (else the nearest of each layer); those with a lane whose nearest baseline point fits the pose, on-route
        first; the best by that point's distance, else the roadblock whose lanes pass nearest."""
        xy, yaw = ego[:2, 3], np.arctan2(ego[1, 0], ego[0, 0])
        layers = (self.roadblocks, self.block_connectors)
        patch = box(*(xy - CANDIDATE_RADIUS_M), *(xy + CANDIDATE_RADIUS_M))
        found = [int(layer.ids[i]) for layer in layers for i in layer.near(patch)]
        if not found:
            found = [
                int(layer.ids[np.argmin(shapely.distance(layer.geoms, Point(*xy)))])
                for layer in layers
                if len(layer.ids)
            ]
        fits: dict[bool, list[tuple[float, int]]] = {True: [], False: []}  # on route -> (distance, roadblock)
        nearest = []  # per roadblock: the distance of its lane passing nearest
        for block in found:
            nearest.append(np.inf)
            for lane in self.lanes_of.get(block, []):
                if lane not in self.baselines:
                    continue
                line = self.baselines[lane]
                d = np.linalg.norm(line - xy, axis=1)
                k = int(np.argmin(d))
                heading = abs(wrap_angle(_headings(line)[k] - yaw))
                nearest[-1] = min(nearest[-1], d[k])
                if heading < HEADING_ERROR_MAX and d[k] < DISPLACEMENT_ERROR_MAX:
                    fits[block in on_route].append((d[k], block))
        for on in (True, False):
            if fits[on]:
                return min(fits[on], key=lambda e: e[0])[1], [b for _, b in fits[on]]
        return found[int(np.argmin(nearest))], found

    def _search(self, start: int, targets: list[int], max_depth: int, forward: bool) -> list[int] | None:
        """navsim ``BreadthFirstSearchRoadBlock.search``: roadblocks in driving order from ``start`` (forward) or
        to it (backward) to the first target found, None without one within ``max_depth`` levels.

        The official queue has no visited set, so a block enters a level once per way to it, and its parent is the
        last block that queued it. Here each level holds a block once, in first-queued order (which target is met
        first), with the rank of its last queueing (which parent is kept): the same paths without the blow-up."""
        key = (start, tuple(sorted(set(targets))), max_depth, forward)
        if key not in self._searches:
            edges, goal = (self.outgoing if forward else self.incoming), set(targets)
            level, parents, path = {start: 0}, [{start: None}], None
            while level and len(parents) <= max_depth:  # len(parents): the level's depth
                hit = next((b for b in level if b in goal), None)
                if hit is not None:
                    path = [hit]
                    for parent in parents[:0:-1]:
                        path.append(parent[path[-1]])
                    path = path[::-1] if forward else path
                    break
                last, parent = {}, {}
                for b, b_rank in level.items():
                    for k, n in enumerate(edges.get(b, [])):
                        if n not in last or (b_rank, k) > last[n]:
                            last[n], parent[n] = (b_rank, k), b
                rank = {n: r for r, n in enumerate(sorted(last, key=last.get))}
                level = {n: rank[n] for n in last}  # first-queued order, last-queued rank
                parents.append(parent)
            self._searches[key] = path
        return self._searches[key]

    def _cut_loop(self, route: list[int]) -> list[int]:
        """``remove_route_loops``: the route up to the first roadblock connector that overlaps an earlier route
        connector by more than LOOP_AREA_M2 (loops close in intersections)."""
        seen = []
        for k, block in enumerate(route):
            if block in self.connector_blocks:
                polygon = self.block_polygon[block]
                if any(shapely.intersection(polygon, p).area > LOOP_AREA_M2 for p in seen):
                    return route[:k]
                seen.append(polygon)
        return route

    def _vector_lines(self, road, region) -> tuple[list[np.ndarray], list[int]]:
        rings = [
            np.asarray(r.coords)[:, :2]
            for p in getattr(road, "geoms", [road])
            if not p.is_empty
            for r in (p.exterior, *p.interiors)
        ]
        inner = road.buffer(-DIVIDER_INSET_M)
        near = (self.boundaries.geoms[i] for i in self.boundaries.near(region))
        dividers = [np.asarray(g.coords)[:, :2] for g in near if inner.contains(g.interpolate(0.5, normalized=True))]
        crossings = [np.asarray(self.crosswalks.geoms[i].exterior.coords)[:, :2] for i in self.crosswalks.near(region)]
        lines = dividers + crossings + rings
        labels = (
            [MAP_CLASSES.index("lane_divider")] * len(dividers)
            + [MAP_CLASSES.index("ped_crossing")] * len(crossings)
            + [MAP_CLASSES.index("road_boundary")] * len(rings)
        )
        return lines, labels

    # ------------------------------------------------------------ PDM-Closed centreline (global frame)
    def _route(self, ego: np.ndarray, route_blocks: list[int]) -> np.ndarray:
        """(P, 3) global x, y, heading of PDM-Closed's centreline; empty without on-route lanes."""
        candidates = [e for b in route_blocks for e in self.lanes_of.get(b, []) if e in self.baselines]
        if not candidates:
            return np.zeros((0, 3))
        start = self._starting_lane(ego, candidates)
        k = route_blocks.index(self.roadblock_of[start])
        target = route_blocks[k : k + ROUTE_SEARCH_DEPTH][-1]
        path = [self.baselines[e] for e in self._dijkstra(start, set(candidates), target)]
        pts = np.concatenate([np.column_stack([p, _headings(p)]) for p in path])
        return pts[np.r_[True, np.linalg.norm(np.diff(pts[:, :2], axis=0), axis=1) > 1e-6]]  # lanes share joints

    def _starting_lane(self, ego: np.ndarray, candidates: list[int]) -> int:
        """On-route lane whose surface holds the rear axle with the least heading error at its nearest baseline
        point (``_get_starting_lane``); otherwise the on-route surface nearest the rear axle (navsim measures from
        the ego footprint, which the map does not know)."""
        xy, yaw = ego[:2, 3], np.arctan2(ego[1, 0], ego[0, 0])
        axle = Point(*xy)
        holding = [e for e in candidates if e in self.surface and self.surface[e].intersects(axle)]
        if holding:

            def error(e):
                line = self.baselines[e]
                return abs(wrap_angle(_headings(line)[np.argmin(np.linalg.norm(line - xy, axis=1))] - yaw))

            return min(holding, key=error)
        return min(candidates, key=lambda e: self.surface[e].distance(axle) if e in self.surface else np.inf)

    def _dijkstra(self, start: int, candidates: set[int], target_block: int) -> list[int]:
        """navsim's ``Dijkstra.search``: cost = baseline length, goal = a lane of ``target_block``; without a
        path, the cheapest of the deepest lanes expanded. Ties go to the earliest queued, as there."""
        queue, dist, depth, parent = [start], [1.0], [1], {start: None}
        expanded: list[tuple[int, float, int]] = []
        end = None
        while queue:
            i = min(range(len(dist)), key=lambda j: (dist[j], j))
            edge, d, dep = queue.pop(i), dist.pop(i), depth.pop(i)
            if self.roadblock_of[edge] == target_block:
                end = edge
                break
            expanded.append((edge, d, dep))
            done = {e for e, _, _ in expanded}
            for nxt in self.successors.get(edge, []):
                if nxt not in candidates:
                    continue
                alt = d + float(np.linalg.norm(np.diff(self.baselines[nxt], axis=0), axis=1).sum())
                if nxt not in done and nxt not in queue:
                    parent[nxt] = edge
                    queue.append(nxt)
                    dist.append(alt)
                    depth.append(dep + 1)
                elif nxt in queue and alt < dist[queue.index(nxt)]:
                    parent[nxt] = edge
                    dist[queue.index(nxt)], depth[queue.index(nxt)] = alt, dep + 1
        if end is None:
            deepest = max(dep for _, _, dep in expanded)
            end = min(((d, n) for n, (e, d, dep) in enumerate(expanded) if dep == deepest))[1]
            end = expanded[end][0]
        path = [end]
        while parent[path[-1]] is not None:
            path.append(parent[path[-1]])
        return path[::-1]
