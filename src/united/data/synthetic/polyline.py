"""Planar polyline and pose helpers for the road builder and the simulator (world frame, numpy)."""

from __future__ import annotations

import numpy as np


def cumulative_length(points: np.ndarray) -> np.ndarray:
    """(P,) arc length at each vertex of a (P, 2) polyline."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(seg)])


def headings(points: np.ndarray) -> np.ndarray:
    """(P,) tangent yaw at each vertex (central differences, one-sided at the ends)."""
    d = np.gradient(points, axis=0)
    return np.arctan2(d[:, 1], d[:, 0])


def left_normals(points: np.ndarray) -> np.ndarray:
    yaw = headings(points)
    return np.stack([-np.sin(yaw), np.cos(yaw)], -1)


def offset(points: np.ndarray, d: float) -> np.ndarray:
    """Shift a polyline by ``d`` metres to its left (negative: right)."""
    return points + d * left_normals(points)


def pose_at(points: np.ndarray, s_cum: np.ndarray, s: np.ndarray | float) -> np.ndarray:
    """(..., 3) x, y, yaw at arc lengths ``s`` (clamped to the polyline)."""
    s = np.clip(np.asarray(s, np.float64), 0.0, s_cum[-1])
    i = np.clip(np.searchsorted(s_cum, s, side="right") - 1, 0, len(points) - 2)
    seg = points[i + 1] - points[i]
    t = ((s - s_cum[i]) / np.maximum(s_cum[i + 1] - s_cum[i], 1e-9))[..., None]
    xy = points[i] + t * seg
    return np.concatenate([xy, np.arctan2(seg[..., 1], seg[..., 0])[..., None]], -1)


def strip_polygon(points: np.ndarray, left: float, right: float) -> np.ndarray:
    """(2P, 2) polygon of the band between offsets ``left`` and ``-right`` around a polyline."""
    return np.concatenate([offset(points, left), offset(points, -right)[::-1]], 0)


def arc(start: np.ndarray, yaw: float, radius: float, angle: float, step: float = 2.0) -> np.ndarray:
    """Circular arc from ``start`` heading ``yaw``; ``angle`` > 0 turns left."""
    n = max(2, int(np.ceil(abs(angle) * radius / step)) + 1)
    sign = np.sign(angle)
    centre = start + sign * radius * np.array([-np.sin(yaw), np.cos(yaw)])
    phi = yaw - sign * np.pi / 2 + np.linspace(0.0, angle, n)
    return centre + radius * np.stack([np.cos(phi), np.sin(phi)], -1)


def straight(start: np.ndarray, yaw: float, length: float, step: float = 5.0) -> np.ndarray:
    n = max(2, int(np.ceil(length / step)) + 1)
    return start + np.linspace(0.0, length, n)[:, None] * np.array([np.cos(yaw), np.sin(yaw)])


def bezier(p0: np.ndarray, yaw0: float, p1: np.ndarray, yaw1: float, n: int = 16) -> np.ndarray:
    """Cubic Bezier joining two poses with matching tangents (lane connectors)."""
    k = 0.4 * np.linalg.norm(p1 - p0)
    c0 = p0 + k * np.array([np.cos(yaw0), np.sin(yaw0)])
    c1 = p1 - k * np.array([np.cos(yaw1), np.sin(yaw1)])
    t = np.linspace(0.0, 1.0, n)[:, None]
    return (1 - t) ** 3 * p0 + 3 * (1 - t) ** 2 * t * c0 + 3 * (1 - t) * t**2 * c1 + t**3 * p1


def curvature(points: np.ndarray) -> np.ndarray:
    """(P,) absolute curvature (1/m) from the turning of consecutive headings."""
    s = cumulative_length(points)
    yaw = np.unwrap(headings(points))
    return np.abs(np.gradient(yaw, s, edge_order=1)) if len(points) > 2 else np.zeros(len(points))


def concat(polylines: list[np.ndarray]) -> np.ndarray:
    """Join polylines end to start, dropping duplicated joint vertices."""
    out = [polylines[0]]
    for p in polylines[1:]:
        out.append(p[1:] if np.linalg.norm(p[0] - out[-1][-1]) < 1e-6 else p)
    return np.concatenate(out, 0)


def inverse_pose_matrix(pose: np.ndarray) -> np.ndarray:
    """(4, 4) world -> local matrix of a planar pose x, y, yaw (closed form, no general inverse)."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    m = np.eye(4)
    m[:2, :2] = [[c, s], [-s, c]]
    m[:2, 3] = -m[:2, :2] @ pose[:2]
    return m
