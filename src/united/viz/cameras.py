"""Camera views with ego-frame geometry projected into them (boxes, map lines, trajectories), titled by name."""

from __future__ import annotations

import numpy as np

from united.data.geometry import box_corners, project_points
from united.data.schema import MAP_CLASSES
from united.viz.bev import MAP_COLOURS

BOX_EDGES = [(0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4), (0, 4), (1, 5), (2, 6), (3, 7)]


def _on_ground(xy: np.ndarray) -> np.ndarray:
    xy = np.asarray(xy, np.float64)
    return np.concatenate([xy[:, :2], np.zeros((len(xy), 1))], 1)


def _plot_projected(ax, points: np.ndarray, ego2img: np.ndarray, style: str, **kw) -> None:
    """A polyline of (P, 3) ego points, broken where a point is behind the camera."""
    uv, ok = project_points(points, ego2img[None])
    ax.plot(np.where(ok[0], uv[0, :, 0], np.nan), np.where(ok[0], uv[0, :, 1], np.nan), style, **kw)


def draw_camera(
    ax,
    image: np.ndarray,
    name: str,
    ego2img: np.ndarray,
    boxes: np.ndarray | None = None,
    lines=(),
    line_labels=(),
    trajectory: np.ndarray | None = None,
    box_color: str = "tab:red",
) -> None:
    """One camera image (H, W, 3) with (N, 7) boxes, map lines on the ground and a trajectory (P, >= 2) projected
    through its (4, 4) ego -> pixel matrix."""
    ax.imshow(image)
    for line, label in zip(lines, line_labels):
        _plot_projected(ax, _on_ground(line), ego2img, "-", color=MAP_COLOURS[MAP_CLASSES[int(label)]], lw=0.6)
    if boxes is not None and len(boxes):
        corners = box_corners(boxes)  # (N, 8, 3)
        uv, ok = project_points(corners.reshape(-1, 3), ego2img[None])
        uv, ok = uv[0].reshape(-1, 8, 2), ok[0].reshape(-1, 8)
        for box_uv, box_ok in zip(uv, ok):
            for a, c in BOX_EDGES:
                if box_ok[a] and box_ok[c]:
                    ax.plot(box_uv[[a, c], 0], box_uv[[a, c], 1], color=box_color, lw=0.7)
    if trajectory is not None and len(trajectory):
        _plot_projected(ax, _on_ground(trajectory), ego2img, "r.-", lw=1)
    h, w = image.shape[:2]
    ax.set_xlim(0, w)
    ax.set_ylim(h, 0)
    ax.set_title(name, fontsize=7)
    ax.axis("off")
