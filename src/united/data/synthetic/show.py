"""Draw one stored frame: the camera grid above a BEV plot of map, agents (+ futures), ego future and route."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from united.data.geometry import box_polygon_xy  # noqa: E402
from united.data.schema import MAP_CLASSES  # noqa: E402
from united.data.synthetic.storage import SyntheticSource  # noqa: E402

LINE_COLOURS = {"lane_divider": "0.5", "ped_crossing": "tab:orange", "road_boundary": "k"}


def show_frame(root: str, out: str, scene: str | None = None, frame: int = 0) -> Path:
    source = SyntheticSource(root)
    scene = scene or next(s for split in ("train", "val", "test") for s in source.scenes(split))
    f = source.load_frame(scene, frame)
    images = f.cameras.images
    fig = plt.figure(figsize=(12, 8))
    cols = (len(images) + 1) // 2
    for v, img in enumerate(images):
        ax = fig.add_subplot(4, cols, v + 1)
        ax.imshow(img)
        ax.set_title(f.cameras.names[v], fontsize=7)
        ax.axis("off")
    ax = fig.add_subplot(2, 1, 2)
    for poly in f.map.polygons.get("drivable_area", []):
        ax.fill(poly[:, 1], poly[:, 0], color="0.9")
    for line, label in zip(f.map.lines, f.map.line_labels):
        ax.plot(line[:, 1], line[:, 0], color=LINE_COLOURS[MAP_CLASSES[label]], lw=0.8)
    ax.plot(f.map.route[:, 1], f.map.route[:, 0], "c--", lw=1, label="route")
    for poly, fut, ok in zip(box_polygon_xy(f.agents.boxes), f.agents.future, f.agents.future_valid):
        ax.fill(poly[:, 1], poly[:, 0], color="tab:blue", alpha=0.7)
        ax.plot(fut[ok, 1], fut[ok, 0], color="tab:blue", lw=0.6)
    ego = f.ego_future
    ax.plot(ego.poses[ego.valid, 1], ego.poses[ego.valid, 0], "r.-", label="ego future")
    ax.set_xlim(40, -40)  # y to the left, as seen from above
    ax.set_ylim(-30, 50)
    ax.set_aspect("equal")
    ax.set_title(f"{f.token}  command={f.ego.command.name}  speed={np.hypot(*f.ego.velocity):.1f} m/s")
    ax.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return Path(out)
