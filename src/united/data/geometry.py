"""Rigid-body and camera geometry shared by the data sources, the model and the metrics (numpy)."""

from __future__ import annotations

import numpy as np


def wrap_angle(yaw: np.ndarray | float) -> np.ndarray:
    """Wrap to [-pi, pi)."""
    return (np.asarray(yaw) + np.pi) % (2 * np.pi) - np.pi


def pose_matrix(x: float, y: float, yaw: float, z: float = 0.0) -> np.ndarray:
    """(4, 4) SE(3) matrix of a planar pose."""
    c, s = np.cos(yaw), np.sin(yaw)
    m = np.eye(4)
    m[:2, :2] = [[c, -s], [s, c]]
    m[:3, 3] = [x, y, z]
    return m


def yaw_of(matrix: np.ndarray) -> float:
    """Heading of a (4, 4) pose: arctan2(R[1, 0], R[0, 0]), the yaw of pyquaternion's ``yaw_pitch_roll`` (z-y'-x'')."""
    return float(np.arctan2(matrix[1, 0], matrix[0, 0]))


def quaternion_yaw(q_wxyz) -> float:
    """Heading as navsim and OpenScene's writer take it from a w, x, y, z quaternion: pyquaternion's
    ``yaw_pitch_roll[0]`` = arctan2(2 (w z - x y), 1 - 2 (y^2 + z^2)). With both pitch and roll this differs from
    the yaw of the rotation matrix (its x y term has the other sign); the official poses use this one."""
    w, x, y, z = np.asarray(q_wxyz, np.float64) / np.linalg.norm(q_wxyz)
    return float(np.arctan2(2 * (w * z - x * y), 1 - 2 * (y * y + z * z)))


def planar_pose(matrix: np.ndarray, yaw: float | None = None) -> np.ndarray:
    """(4, 4) SE(2) part of a pose: its x, y and heading (``yaw``, by default that of the matrix), pitch and roll
    dropped, its height kept. navsim moves every 2-D point with such a pose (``StateSE2``)."""
    m = np.asarray(matrix, np.float64)
    return pose_matrix(m[0, 3], m[1, 3], yaw_of(m) if yaw is None else yaw, m[2, 3])


def relative_pose(src2global: np.ndarray, dst2global: np.ndarray) -> np.ndarray:
    """(4, 4) transform taking points of frame ``src`` into frame ``dst``."""
    return np.linalg.inv(dst2global) @ src2global


def transform_points(points: np.ndarray, transform: np.ndarray) -> np.ndarray:
    """Apply a (4, 4) transform to (..., 2) or (..., 3) points (2-D points stay on z = 0)."""
    pts = np.asarray(points, dtype=np.float64)
    d = pts.shape[-1]
    xyz = pts if d == 3 else np.concatenate([pts, np.zeros(pts.shape[:-1] + (1,))], -1)
    out = xyz @ transform[:3, :3].T + transform[:3, 3]
    return out[..., :d]


def transform_yaw(yaw: np.ndarray, transform: np.ndarray) -> np.ndarray:
    return wrap_angle(np.asarray(yaw) + np.arctan2(transform[1, 0], transform[0, 0]))


def transform_boxes(boxes: np.ndarray, transform: np.ndarray) -> np.ndarray:
    """Move (N, 7) boxes ``x, y, z, l, w, h, yaw`` by a (4, 4) transform."""
    out = np.array(boxes, dtype=np.float64, copy=True)
    out[:, :3] = transform_points(out[:, :3], transform)
    out[:, 6] = transform_yaw(out[:, 6], transform)
    return out


def rotate_vectors(vectors: np.ndarray, transform: np.ndarray) -> np.ndarray:
    """Rotate (..., 2) velocity-like vectors by the yaw part of a transform."""
    return np.asarray(vectors) @ transform[:2, :2].T


def box_corners(boxes: np.ndarray) -> np.ndarray:
    """(N, 8, 3) corners of centred boxes; bottom face first (FL, RL, RR, FR), then the top face."""
    boxes = np.asarray(boxes, dtype=np.float64)
    sign = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], dtype=np.float64) * 0.5
    xy = sign[None] * boxes[:, None, 3:5]  # (N, 4, 2) in the box frame
    c, s = np.cos(boxes[:, 6])[:, None], np.sin(boxes[:, 6])[:, None]
    x = xy[..., 0] * c - xy[..., 1] * s + boxes[:, None, 0]
    y = xy[..., 0] * s + xy[..., 1] * c + boxes[:, None, 1]
    z0 = boxes[:, None, 2] - boxes[:, None, 5] / 2
    z1 = boxes[:, None, 2] + boxes[:, None, 5] / 2
    bottom = np.stack([x, y, np.broadcast_to(z0, x.shape)], -1)
    top = np.stack([x, y, np.broadcast_to(z1, x.shape)], -1)
    return np.concatenate([bottom, top], 1)


def box_polygon_xy(boxes: np.ndarray) -> np.ndarray:
    """(N, 4, 2) BEV footprints (FL, RL, RR, FR)."""
    return box_corners(boxes)[:, :4, :2]


def project_points(points: np.ndarray, ego2img: np.ndarray, min_depth: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """Project (N, 3) ego points into V cameras.

    Returns ``uv`` (V, N, 2) pixels and ``valid`` (V, N): in front of the camera by ``min_depth``.
    Points behind a camera are never valid (their pixel coordinates are meaningless)."""
    pts = np.concatenate([np.asarray(points, np.float64), np.ones((len(points), 1))], -1)
    cam = np.einsum("vij,nj->vni", np.asarray(ego2img, np.float64), pts)
    depth = cam[..., 2]
    valid = depth > min_depth
    uv = cam[..., :2] / np.where(valid, depth, 1.0)[..., None]
    return uv, valid


def resample_polyline(points: np.ndarray, num: int) -> np.ndarray:
    """Resample a (P, 2) polyline to ``num`` points evenly spaced by arc length."""
    pts = np.asarray(points, np.float64)
    if len(pts) == 1:
        return np.repeat(pts, num, 0)
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        return np.repeat(pts[:1], num, 0)
    q = np.linspace(0.0, s[-1], num)
    return np.stack([np.interp(q, s, pts[:, 0]), np.interp(q, s, pts[:, 1])], -1)
