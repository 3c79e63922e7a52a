"""nuPlan map GeoPackage reader (no nuplan-devkit): sqlite3 + the GeoPackage binary header + shapely WKB.

Layout: ``$NUPLAN_MAPS_ROOT/<map_location>/<map_version>/map.gpkg`` (e.g. ``us-nv-las-vegas-strip/9.15.1915``).
Layers and the columns read (nuPlan names):

* ``lanes_polygons`` (fid, lane_group_fid = roadblock), ``lane_connectors`` (fid, exit_lane_fid = lane it
  leaves, entry_lane_fid = lane it enters, lane_group_connector_fid = roadblock connector),
  ``gen_lane_connectors_scaled_width_polygons`` (lane_connector_fid; the connector surfaces),
  ``baseline_paths`` (lane_fid or lane_connector_fid; the centrelines), ``boundaries``, ``crosswalks``,
  ``roadblocks``, ``roadblock_connectors``, ``intersections``, ``carpark_areas``.

Vector-map GT (our choice; nuPlan has no MapTR GT): road_boundary = rings of the union of roadblocks,
roadblock connectors, intersections and car parks; lane_divider = ``boundaries`` lines whose midpoint is
more than 0.5 m inside that union; ped_crossing = crosswalk rings.
"""

from __future__ import annotations

import sqlite3
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import shapely
from shapely.geometry import LineString, Point
from shapely.ops import unary_union

from united.data.geometry import transform_points
from united.data.schema import MAP_CLASSES, MapData
from united.data.sources import DEFAULT_BEV_RANGE, DataError, crop_lines, local_polygons

# GeoPackage blob header: "GP", version, flags; flags bits 1-3 give the envelope size.
_ENVELOPE_BYTES = {0: 0, 1: 32, 2: 48, 3: 48, 4: 64}
LAYERS = ("lanes_polygons", "lane_connectors", "gen_lane_connectors_scaled_width_polygons", "baseline_paths",
          "boundaries", "crosswalks", "roadblocks", "roadblock_connectors", "intersections", "carpark_areas")
DIVIDER_INSET_M = 0.5
QUERY_RADIUS_M = 100.0  # PDM's map_radius


def parse_gpkg_geometry(blob: bytes, where: str):
    """Shapely geometry of a GeoPackage binary blob (header + envelope + WKB)."""
    blob = bytes(blob)
    if blob[:2] != b"GP":
        raise DataError(f"{where}: geometry blob does not start with the GeoPackage magic 'GP'")
    envelope = (blob[3] >> 1) & 0b111
    if envelope not in _ENVELOPE_BYTES:
        raise DataError(f"{where}: invalid GeoPackage envelope code {envelope}")
    return shapely.from_wkb(blob[8 + _ENVELOPE_BYTES[envelope]:])


def read_layer(path: Path, layer: str) -> list[dict]:
    """Rows of a GeoPackage table as dicts; the registered geometry column is parsed into ``geometry``."""
    con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    try:
        if not con.execute("SELECT 1 FROM gpkg_contents WHERE table_name=?", (layer,)).fetchone():
            raise DataError(f"{path}: GeoPackage has no layer '{layer}' in gpkg_contents")
        geom = con.execute("SELECT column_name FROM gpkg_geometry_columns WHERE table_name=?", (layer,)).fetchone()
        cur = con.execute(f'SELECT * FROM "{layer}"')
        names = [d[0] for d in cur.description]
        rows = [dict(zip(names, r)) for r in cur.fetchall()]
    except sqlite3.DatabaseError as e:
        raise DataError(f"{path}: cannot read GeoPackage layer '{layer}' ({e})") from e
    finally:
        con.close()
    if geom:
        for r in rows:
            r["geometry"] = parse_gpkg_geometry(r.pop(geom[0]), f"{path}:{layer} fid {r.get('fid')}")
    return rows


def find_gpkg(maps_root: Path, map_location: str) -> Path:
    found = sorted(Path(maps_root, map_location).glob("*/map.gpkg"))
    if not found:
        raise DataError(f"{maps_root}: no '{map_location}/<version>/map.gpkg' (NUPLAN_MAPS_ROOT layout)")
    return found[-1]


@dataclass
class _Layer:
    ids: np.ndarray  # (K,) int64 fid per geometry
    geoms: list
    tree: shapely.STRtree = field(init=False)

    def __post_init__(self):
        self.tree = shapely.STRtree(self.geoms)

    def near(self, region) -> list[int]:
        return sorted(self.tree.query(region).tolist())


def _layer(rows: list[dict], id_key: str = "fid") -> _Layer:
    return _Layer(np.asarray([int(r[id_key]) for r in rows], np.int64), [r["geometry"] for r in rows])


class NuplanMap:
    """One nuPlan map location, queried per frame into a MapData in that frame's ego frame."""

    def __init__(self, gpkg: Path):
        self.path = Path(gpkg)
        rows = {name: read_layer(self.path, name) for name in LAYERS}
        self.lanes = _layer(rows["lanes_polygons"])
        self.connectors = _layer(rows["gen_lane_connectors_scaled_width_polygons"], "lane_connector_fid")
        self.drivable = _layer([*rows["roadblocks"], *rows["roadblock_connectors"],
                                *rows["intersections"], *rows["carpark_areas"]])
        self.intersections = _layer(rows["intersections"])
        self.carparks = _layer(rows["carpark_areas"])
        self.crosswalks = _layer(rows["crosswalks"])
        self.boundaries = _layer(rows["boundaries"])
        self.baselines = {int(r["lane_fid"] if r.get("lane_fid") is not None else r["lane_connector_fid"]):
                          r["geometry"] for r in rows["baseline_paths"]}
        self.roadblock_of = {int(r["fid"]): str(r["lane_group_fid"]) for r in rows["lanes_polygons"]}
        self.successors: dict[int, list[int]] = {}
        for r in rows["lane_connectors"]:
            self.successors.setdefault(int(r["exit_lane_fid"]), []).append(int(r["fid"]))
            self.successors[int(r["fid"])] = [int(r["entry_lane_fid"])]
            self.roadblock_of[int(r["fid"])] = str(r["lane_group_connector_fid"])

    def query(self, ego2global: np.ndarray, roadblock_ids: list[str], red_connector_ids: list[int],
              bev_range=DEFAULT_BEV_RANGE) -> MapData:
        centre = Point(ego2global[0, 3], ego2global[1, 3])
        region = centre.buffer(QUERY_RADIUS_M)
        road = unary_union([self.drivable.geoms[i] for i in self.drivable.near(region)])
        lines, labels = self._vector_lines(road, region)
        lines, labels = crop_lines(lines, labels, ego2global, bev_range)
        lane_idx, conn_idx = self.lanes.near(region), self.connectors.near(region)
        lane_ids = [int(self.lanes.ids[i]) for i in lane_idx]
        conn_ids = [int(self.connectors.ids[i]) for i in conn_idx]
        ids = [i for i in lane_ids + conn_ids if i in self.baselines]
        g2e = np.linalg.inv(ego2global)
        centerlines = [transform_points(np.asarray(self.baselines[i].coords)[:, :2], g2e).astype(np.float32)
                       for i in ids]
        route_set = {i for i in ids if self.roadblock_of.get(i) in set(map(str, roadblock_ids))}
        red = set(red_connector_ids)
        polygons = {
            "drivable_area": local_polygons(list(getattr(road, "geoms", [road])), ego2global),
            "lane": local_polygons([self.lanes.geoms[i] for i in lane_idx], ego2global),
            "lane_connector": local_polygons([self.connectors.geoms[i] for i in conn_idx], ego2global),
            "intersection": local_polygons([self.intersections.geoms[i]
                                            for i in self.intersections.near(region)], ego2global),
            "crosswalk": local_polygons([self.crosswalks.geoms[i] for i in self.crosswalks.near(region)], ego2global),
            "red_light": local_polygons([self.connectors.geoms[i] for i in conn_idx
                                         if int(self.connectors.ids[i]) in red], ego2global),
            "carpark": local_polygons([self.carparks.geoms[i] for i in self.carparks.near(region)], ego2global),
        }
        route = self._route(centerlines, ids, route_set)
        return MapData(lines=lines, line_labels=labels, centerlines=centerlines,
                       centerline_ids=np.asarray(ids, np.int64),
                       successors={i: self.successors.get(i, []) for i in ids}, polygons=polygons,
                       route=route, route_lane_ids=np.asarray(sorted(route_set), np.int64), available=True)

    def _vector_lines(self, road, region) -> tuple[list[np.ndarray], list[int]]:
        rings = [np.asarray(r.coords)[:, :2] for p in getattr(road, "geoms", [road]) if not p.is_empty
                 for r in (p.exterior, *p.interiors)]
        inner = road.buffer(-DIVIDER_INSET_M)
        dividers = [np.asarray(g.coords)[:, :2] for g in (self.boundaries.geoms[i] for i in self.boundaries.near(region))
                    if inner.contains(g.interpolate(0.5, normalized=True))]
        crossings = [np.asarray(self.crosswalks.geoms[i].exterior.coords)[:, :2] for i in self.crosswalks.near(region)]
        lines = dividers + crossings + rings
        labels = ([MAP_CLASSES.index("lane_divider")] * len(dividers) + [MAP_CLASSES.index("ped_crossing")]
                  * len(crossings) + [MAP_CLASSES.index("road_boundary")] * len(rings))
        return lines, labels

    def _route(self, centerlines: list[np.ndarray], ids: list[int], route_set: set[int]) -> np.ndarray:
        """Route centreline (P, 3): from the on-route centreline nearest the ego, follow on-route successors."""
        by_id = dict(zip(ids, centerlines))
        on_route = [i for i in ids if i in route_set]
        if not on_route:
            return np.zeros((0, 3), np.float32)
        origin = Point(0.0, 0.0)
        current = min(on_route, key=lambda i: LineString(by_id[i]).distance(origin) if len(by_id[i]) > 1 else 1e9)
        chain, seen = [current], {current}
        while True:
            nxt = [s for s in self.successors.get(chain[-1], []) if s in route_set and s in by_id and s not in seen]
            if not nxt:
                break
            chain.append(nxt[0])
            seen.add(nxt[0])
        pts = np.concatenate([by_id[i] for i in chain])
        pts = pts[np.r_[True, np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-6]]  # drop repeated joints
        d = np.diff(pts, axis=0)  # heading of each point = that of the segment it starts (the last repeats)
        yaw = np.append(np.arctan2(d[:, 1], d[:, 0]), np.arctan2(d[-1, 1], d[-1, 0]) if len(d) else 0.0)
        return np.concatenate([pts, yaw[:, None]], 1).astype(np.float32)

