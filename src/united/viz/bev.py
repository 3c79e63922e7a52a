"""Bird's-eye views in the ego frame, drawn the way the road looks from above and from the front camera:
x (forward) points up, +y (left) is drawn on the left. Every BEV picture of the project goes through ``setup``,
which sets the axis limits explicitly (never toggles them), so shared axes and repeated calls cannot mirror it."""

from __future__ import annotations

import numpy as np

from united.data.geometry import box_polygon_xy
from united.data.schema import MAP_CLASSES, Frame

Extent = tuple[float, float, float, float]  # x_min, x_max, y_min, y_max in the ego frame (m)
DEFAULT_EXTENT: Extent = (-30.0, 60.0, -40.0, 40.0)
MAP_COLOURS = {"lane_divider": "0.5", "ped_crossing": "tab:orange", "road_boundary": "k"}
EGO_MARKER = np.array([[2.0, 0.0], [-1.0, 1.0], [-1.0, -1.0]])  # a triangle at the origin pointing forward


def to_axes(xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(horizontal, vertical) plot coordinates of ego-frame points (..., >= 2): (y, x)."""
    xy = np.asarray(xy, np.float64)
    return xy[..., 1], xy[..., 0]


def setup(ax, extent: Extent = DEFAULT_EXTENT, title: str | None = None) -> None:
    """Ego-frame axes: the horizontal axis is y, decreasing to the right (+y left), the vertical one x, equal scale."""
    x_min, x_max, y_min, y_max = extent
    ax.set_xlim(y_max, y_min)
    ax.set_ylim(x_min, x_max)
    ax.set_aspect("equal")
    ax.set_xlabel("y (left) [m]")
    ax.set_ylabel("x (forward) [m]")
    if title:
        ax.set_title(title, fontsize=8)


def draw_ego(ax, color: str = "k") -> None:
    ax.fill(*to_axes(EGO_MARKER), color=color, zorder=5)


def draw_polygons(ax, polygons: list[np.ndarray], color: str = "0.9", **style) -> None:
    for poly in polygons:
        ax.fill(*to_axes(poly), color=color, **style)


def draw_map_lines(ax, lines, labels, lw: float = 0.8) -> None:
    """Map polylines (P, 2), coloured by their MAP_CLASSES index."""
    for line, label in zip(lines, labels):
        ax.plot(*to_axes(line), color=MAP_COLOURS[MAP_CLASSES[int(label)]], lw=lw)


def draw_boxes(ax, boxes: np.ndarray, color: str = "tab:blue", fill: bool = True, lw: float = 0.8) -> None:
    """Footprints of (N, 7) centred boxes, filled or as outlines."""
    for poly in box_polygon_xy(np.asarray(boxes).reshape(-1, 7)):
        if fill:
            ax.fill(*to_axes(poly), color=color, alpha=0.7)
        else:
            ax.plot(*to_axes(np.concatenate([poly, poly[:1]])), color=color, lw=lw)


def draw_trajectory(ax, poses: np.ndarray, style: str = "r.-", label: str | None = None, **kw):
    """A (P, >= 2) path or trajectory; returns its Line2D."""
    return ax.plot(*to_axes(poses), style, label=label, **kw)[0]


def draw_frame(ax, f: Frame, extent: Extent = DEFAULT_EXTENT) -> None:
    """The ground truth of one frame: drivable area, map lines, route, agents with their futures, ego future."""
    draw_polygons(ax, f.map.polygons.get("drivable_area", []))
    draw_map_lines(ax, f.map.lines, f.map.line_labels)
    if len(f.map.route):
        draw_trajectory(ax, f.map.route, "c--", label="route", lw=1)
    draw_boxes(ax, f.agents.boxes)
    for fut, ok in zip(f.agents.future, f.agents.future_valid):
        draw_trajectory(ax, fut[ok], "-", color="tab:blue", lw=0.6)
    ego = f.ego_future
    draw_trajectory(ax, ego.poses[ego.valid], "r.-", label="ego future")
    draw_ego(ax)
    setup(ax, extent, f"{f.token}  command={f.ego.command.name}  speed={np.hypot(*f.ego.velocity):.1f} m/s")
    ax.legend(loc="upper right", fontsize=7)
