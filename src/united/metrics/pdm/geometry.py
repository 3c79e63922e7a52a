"""Polygon helpers for the PDM scorer: ego footprints, STRtree occupancy maps, polyline projection."""

from __future__ import annotations

import numpy as np
import shapely

from .common import EGO_FRONT_LENGTH, EGO_REAR_LENGTH, EGO_WIDTH, REAR_AXLE_TO_CENTER, StateIndex

# BBCoordsIndex order of the official scorer.
FRONT_LEFT, REAR_LEFT, REAR_RIGHT, FRONT_RIGHT, CENTER = range(5)


def ego_coords(states: np.ndarray) -> np.ndarray:
    """(..., 11) rear-axle states -> (..., 5, 2) corners FL, RL, RR, FR and the box centre."""
    local = np.array(
        [
            [EGO_FRONT_LENGTH, EGO_WIDTH / 2],
            [-EGO_REAR_LENGTH, EGO_WIDTH / 2],
            [-EGO_REAR_LENGTH, -EGO_WIDTH / 2],
            [EGO_FRONT_LENGTH, -EGO_WIDTH / 2],
            [REAR_AXLE_TO_CENTER, 0.0],
        ]
    )
    return _place(local, states[..., StateIndex.X], states[..., StateIndex.Y], states[..., StateIndex.HEADING])


def box_coords(x: np.ndarray, y: np.ndarray, yaw: np.ndarray, length: np.ndarray, width: np.ndarray) -> np.ndarray:
    """(...,) centred boxes -> (..., 4, 2) corners FL, RL, RR, FR."""
    sign = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], np.float64) * 0.5
    local = sign * np.stack([length, width], -1)[..., None, :]  # (..., 4, 2)
    c, s = np.cos(yaw)[..., None], np.sin(yaw)[..., None]
    return np.stack(
        [x[..., None] + c * local[..., 0] - s * local[..., 1], y[..., None] + s * local[..., 0] + c * local[..., 1]], -1
    )


def _place(local: np.ndarray, x: np.ndarray, y: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    c, s = np.cos(yaw)[..., None], np.sin(yaw)[..., None]
    return np.stack(
        [x[..., None] + c * local[:, 0] - s * local[:, 1], y[..., None] + s * local[:, 0] + c * local[:, 1]], -1
    )


class OccupancyMap:
    """Named polygons with an STRtree (PDMOccupancyMap)."""

    def __init__(self, tokens: list[str], polygons: np.ndarray):
        self.tokens = tokens
        self.polygons = np.asarray(polygons, dtype=object)
        self.tree = shapely.STRtree(self.polygons)

    def __len__(self) -> int:
        return len(self.tokens)

    def query(self, geoms: np.ndarray, predicate: str = "intersects") -> np.ndarray:
        """(2, K) pairs (index into ``geoms``, index into this map)."""
        if not len(self.tokens):
            return np.zeros((2, 0), np.int64)
        return self.tree.query(geoms, predicate=predicate)

    def points_in(self, points: np.ndarray) -> np.ndarray:
        """(M, 2) points -> (M, P) bool, True where point m lies inside polygon p."""
        inside = np.zeros((len(points), len(self.tokens)), bool)
        if len(self.tokens) and len(points):
            pts, polys = self.query(shapely.points(points), predicate="within")
            inside[pts, polys] = True
        return inside


def interpolate_polyline(line: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Poses (..., 3) x, y, heading at arc lengths ``s`` along a (P, 2) polyline (clamped at the ends)."""
    seg = np.diff(line, axis=0)
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(seg, axis=-1))])
    heading = np.unwrap(np.arctan2(seg[:, 1], seg[:, 0]))
    x, y = np.interp(s, cum, line[:, 0]), np.interp(s, cum, line[:, 1])
    k = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1)
    return np.stack([x, y, heading[k]], -1)
