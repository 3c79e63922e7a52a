"""OpenCV rasteriser: sky, ground, road paint and shaded cuboids, near-plane clipped, painter-ordered."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from united.data.geometry import box_corners
from united.data.schema import Cameras
from united.data.synthetic import polyline as pl
from united.data.synthetic.roads import GREEN, YELLOW, RoadNetwork
from united.data.synthetic.world import Snapshot

# RGB class colours (index = AGENT_CLASSES).
CLASS_COLOURS = np.array(
    [
        (40, 90, 210),
        (235, 140, 30),
        (210, 200, 40),
        (150, 90, 40),
        (200, 170, 0),
        (230, 110, 190),
        (120, 40, 160),
        (50, 200, 70),
        (255, 80, 0),
        (235, 235, 235),
    ],
    np.float32,
)
SIGNAL_COLOURS = {GREEN: (40, 255, 60), YELLOW: (255, 220, 0)}
RED_SIGNAL = (255, 30, 30)
SKY_TOP, SKY_HORIZON = np.array([90, 140, 215]), np.array([190, 210, 235])
OFFROAD, ASPHALT, WHITE, YELLOW_PAINT, POLE = (96, 118, 80), (70, 70, 74), (225, 225, 225), (230, 190, 40), (60, 60, 60)
# Box faces as corner indices of geometry.box_corners (bottom FL, RL, RR, FR, then top); the bottom is never seen.
FACES = np.array([[4, 5, 6, 7], [0, 3, 7, 4], [1, 5, 6, 2], [0, 4, 5, 1], [3, 2, 6, 7]])
SUN = np.array([0.35, 0.5, 0.8]) / np.linalg.norm([0.35, 0.5, 0.8])


@dataclass(frozen=True)
class RenderConfig:
    lighting: bool = False  # per-scene brightness / colour change
    noise: bool = False  # Gaussian pixel noise
    occlusion: bool = False  # random grey patches
    near: float = 0.3  # near plane (m); polygons are clipped against it before projection
    max_distance: float = 90.0


def clip_near_batch(polys: np.ndarray, near: float) -> tuple[np.ndarray, np.ndarray]:
    """Sutherland-Hodgman clip of N convex (N, K, 3) camera-frame polygons to z >= near, all at once.

    Returns candidate vertices (N, 2K, 3) (each corner, then its edge's crossing) and a keep mask (N, 2K)."""
    a, b = polys, np.roll(polys, -1, 1)
    za, zb = a[..., 2:], b[..., 2:]
    crossing = a + (near - za) / np.where(zb == za, 1.0, zb - za) * (b - a)
    n, k = polys.shape[:2]
    pts = np.stack([a, crossing], 2).reshape(n, 2 * k, 3)
    keep = np.stack([za[..., 0] >= near, (za[..., 0] >= near) != (zb[..., 0] >= near)], 2).reshape(n, 2 * k)
    return pts, keep


def clip_near(poly: np.ndarray, near: float) -> np.ndarray:
    """Clip one (K, 3) camera-frame polygon to z >= near."""
    pts, keep = clip_near_batch(poly[None], near)
    return pts[0][keep[0]]


def _band_quads(line: np.ndarray, width: float, dash: tuple[float, float] | None = None) -> np.ndarray:
    """(N, 4, 2) quads covering a painted line; ``dash`` = (on, off) metres."""
    length = pl.cumulative_length(line)[-1]
    if dash is not None:
        starts = np.arange(0.0, length - dash[0], dash[0] + dash[1])
        s = np.stack([starts, starts + dash[0]], 1)
    else:
        s_v = pl.cumulative_length(line)
        s = np.stack([s_v[:-1], s_v[1:]], 1)
    s = s[s[:, 1] - s[:, 0] > 1e-3]
    pose = pl.pose_at(line, pl.cumulative_length(line), s)  # (N, 2, 3)
    normal = np.stack([-np.sin(pose[..., 2]), np.cos(pose[..., 2])], -1) * width / 2
    xy = pose[..., :2]
    return np.stack(
        [xy[:, 0] + normal[:, 0], xy[:, 1] + normal[:, 1], xy[:, 1] - normal[:, 1], xy[:, 0] - normal[:, 0]], 1
    )


def _road_quads(ref: np.ndarray, half: float) -> np.ndarray:
    left, right = pl.offset(ref, half), pl.offset(ref, -half)
    return np.stack([left[:-1], left[1:], right[1:], right[:-1]], 1)


def _zebra(polygon: np.ndarray, bar: float = 0.5) -> np.ndarray:
    centre = polygon.mean(0)
    along, across = (polygon[0] - polygon[1]) / 2, (polygon[1] - polygon[2]) / 2
    n = int(np.linalg.norm(across) * 2 / (2 * bar))
    quads = []
    for k in range(n):
        v0, v1 = (
            -1 + 2 * k * 2 * bar / (2 * np.linalg.norm(across)),
            -1 + (2 * k + 1) * 2 * bar / (2 * np.linalg.norm(across)),
        )
        quads.append(
            [
                centre + along + v0 * across,
                centre - along + v0 * across,
                centre - along + v1 * across,
                centre + along + v1 * across,
            ]
        )
    return np.asarray(quads).reshape(-1, 4, 2)


def ground_layers(net: RoadNetwork) -> list[tuple[tuple[int, int, int], np.ndarray]]:
    """Flat ground quads (N, 4, 2) per colour, in drawing order (asphalt under paint)."""
    half = net.lanes_per_direction * net.lane_width
    asphalt = [_road_quads(r.reference, half) for r in net.roads] + [j.polygon[None] for j in net.intersections]
    white, yellow = [], []
    for line, kind in net.paint:
        if kind == "yellow":
            yellow += [_band_quads(pl.offset(line, d), 0.12) for d in (0.12, -0.12)]
        elif kind == "dashed":
            white.append(_band_quads(line, 0.12, dash=(3.0, 6.0)))
        else:
            white.append(_band_quads(line, 0.4 if kind == "stop" else 0.15))
    white += [_zebra(cw.polygon) for cw in net.crosswalks]
    return [(ASPHALT, np.concatenate(asphalt)), (WHITE, np.concatenate(white)), (YELLOW_PAINT, np.concatenate(yellow))]


class SceneRenderer:
    """Renders every camera of a rig for snapshots of one scene."""

    def __init__(
        self, net: RoadNetwork, cameras: Cameras, config: RenderConfig = RenderConfig(), seed: int = 0
    ) -> None:
        self.net, self.cameras, self.config = net, cameras, config
        self.layers = [(c, np.concatenate([q, np.zeros(q.shape[:2] + (1,))], -1)) for c, q in ground_layers(net)]
        self.rng = np.random.default_rng(seed)
        self.gain = self.rng.uniform([0.45, 0.45, 0.5], [1.25, 1.2, 1.2]) if config.lighting else np.ones(3)
        h, w = cameras.image_size
        rows = np.linspace(0, 1, h)[:, None]
        sky = SKY_TOP * (1 - rows) + SKY_HORIZON * rows
        self.background = np.where(np.arange(h)[:, None] < cameras.intrinsics[0, 1, 2], sky, np.array(OFFROAD))
        self.background = np.repeat(self.background[:, None], w, 1).astype(np.uint8)
        self.ego2cam = np.linalg.inv(cameras.cam2ego.astype(np.float64))  # (V, 4, 4)

    def render(self, snap: Snapshot) -> np.ndarray:
        """(V, H, W, 3) uint8 RGB images of the snapshot."""
        world2ego = pl.inverse_pose_matrix(snap.ego_pose)
        boxes, colours = self._boxes(snap)
        images = np.stack(
            [self._render_view(v, self.ego2cam[v] @ world2ego, boxes, colours) for v in range(self.cameras.num_views)]
        )
        return self._effects(images)

    def _boxes(self, snap: Snapshot) -> tuple[np.ndarray, np.ndarray]:
        boxes, colours = [snap.boxes], [CLASS_COLOURS[snap.labels]]
        for j, junction in enumerate(self.net.intersections):
            for arm, (x, y, yaw) in junction.lights.items():
                colour = SIGNAL_COLOURS.get(self.net.arm_state(j, arm, snap.time), RED_SIGNAL)
                boxes.append(np.array([[x, y, 2.6, 0.25, 0.25, 5.2, yaw], [x, y, 5.6, 0.5, 0.5, 1.1, yaw]]))
                colours.append(np.array([POLE, colour], np.float32))
        return np.concatenate(boxes), np.concatenate(colours)

    def _project(self, view: int, cam: np.ndarray) -> np.ndarray:
        uvw = cam @ self.cameras.intrinsics[view].T.astype(np.float64)
        return np.clip(uvw[..., :2] / uvw[..., 2:3], -1e5, 1e5)

    def _clipped_pixels(self, view: int, cam: np.ndarray) -> list[np.ndarray]:
        """Pixel polygons (int32) of camera-frame polygons (N, K, 3) in front of the near plane; the ones
        crossing it are clipped (drawing order within one colour does not matter)."""
        whole = (cam[..., 2] >= self.config.near).all(1)
        pts, keep = clip_near_batch(cam[~whole], self.config.near)
        uv = np.round(self._project(view, np.where(keep[..., None], pts, 1.0))).astype(np.int32)
        return [
            *np.round(self._project(view, cam[whole])).astype(np.int32),
            *(p[k] for p, k in zip(uv, keep) if k.sum() >= 3),
        ]

    def _render_view(self, view: int, world2cam: np.ndarray, boxes: np.ndarray, colours: np.ndarray) -> np.ndarray:
        img = self.background.copy()
        near, reach = self.config.near, self.config.max_distance
        cam_pos = -world2cam[:3, :3].T @ world2cam[:3, 3]
        for colour, quads in self.layers:
            quads = quads[np.linalg.norm(quads[:, 0, :2] - cam_pos[:2], axis=1) < reach]
            cam = quads @ world2cam[:3, :3].T + world2cam[:3, 3]  # (N, 4, 3)
            cv2.fillPoly(img, self._clipped_pixels(view, cam[(cam[..., 2] >= near).any(1)]), colour)
        self._draw_boxes(img, view, world2cam, boxes, colours)
        return img

    def _draw_boxes(
        self, img: np.ndarray, view: int, world2cam: np.ndarray, boxes: np.ndarray, colours: np.ndarray
    ) -> None:
        """Painter's algorithm: boxes far to near; per box only the faces turned to the camera."""
        corners = box_corners(boxes)  # (N, 8, 3) world
        cam = corners @ world2cam[:3, :3].T + world2cam[:3, 3]
        centre = cam.mean(1)  # (N, 3)
        dist = np.linalg.norm(centre, axis=1)
        keep = (dist < self.config.max_distance) & (cam[..., 2] >= self.config.near).any(1)
        order = np.flatnonzero(keep)[np.argsort(-dist[keep])]
        faces = cam[order][:, FACES]  # (M, 5, 4, 3)
        mid = faces.mean(2)
        facing = ((mid - centre[order, None]) * mid).sum(-1) < 0  # (M, 5) outward normal towards the camera
        normals_w = corners[order][:, FACES].mean(2) - corners[order].mean(1)[:, None]  # (M, 5, 3) outward, world
        normals_w /= np.linalg.norm(normals_w, axis=-1, keepdims=True)
        shade = 0.45 + 0.55 * np.clip(normals_w @ SUN, 0, 1)  # (M, 5)
        box_i, face_i = np.nonzero(facing)  # row-major: far boxes first
        pts, ok = clip_near_batch(faces[box_i, face_i], self.config.near)
        uv = np.round(self._project(view, np.where(ok[..., None], pts, 1.0))).astype(np.int32)
        tint = colours[order][box_i] * shade[box_i, face_i][:, None]  # (F, 3)
        h, w = img.shape[:2]
        for poly, k, colour in zip(uv, ok, tint.tolist()):
            poly = poly[k]
            if (
                len(poly) < 3
                or (poly[:, 0] < 0).all()
                or (poly[:, 0] >= w).all()
                or (poly[:, 1] >= h).all()
                or (poly[:, 1] < 0).all()
            ):
                continue
            cv2.fillPoly(img, [poly], colour)
            cv2.polylines(img, [poly], True, [c * 0.6 for c in colour], 1)

    def _effects(self, images: np.ndarray) -> np.ndarray:
        if not (self.config.lighting or self.config.noise or self.config.occlusion):
            return images
        out = images.astype(np.float32) * self.gain
        if self.config.noise:
            out += self.rng.normal(0.0, 6.0, out.shape)
        if self.config.occlusion:
            v, h, w, _ = out.shape
            for view in range(v):
                ph, pw = int(self.rng.uniform(0.1, 0.3) * h), int(self.rng.uniform(0.1, 0.3) * w)
                y0, x0 = int(self.rng.integers(0, h - ph + 1)), int(self.rng.integers(0, w - pw + 1))
                out[view, y0 : y0 + ph, x0 : x0 + pw] = 128.0
        return np.clip(out, 0, 255).astype(np.uint8)
