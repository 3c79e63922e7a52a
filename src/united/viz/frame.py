"""One frame as a picture: its cameras (boxes and map lines projected) above its BEV."""

from __future__ import annotations

from pathlib import Path

from matplotlib.figure import Figure

from united.data.schema import Frame
from united.viz.bev import DEFAULT_EXTENT, Extent, draw_frame
from united.viz.cameras import draw_camera


def frame_figure(f: Frame, extent: Extent = DEFAULT_EXTENT) -> Figure:
    """Cameras in two rows (titled by name) above the BEV of ``f`` (whose images must be loaded)."""
    images = f.cameras.images
    if images is None:
        raise ValueError(f"frame {f.token}: load it with images to draw its cameras")
    cols = (len(images) + 1) // 2
    fig = Figure(figsize=(max(3 * cols, 8), 9))
    ego2img = f.cameras.ego2img
    for v, (image, name) in enumerate(zip(images, f.cameras.names)):
        draw_camera(
            fig.add_subplot(4, cols, v + 1),
            image,
            name,
            ego2img[v],
            f.agents.boxes,
            f.map.lines,
            f.map.line_labels,
            f.ego_future.poses[f.ego_future.valid],
        )
    draw_frame(fig.add_subplot(2, 1, 2), f, extent)
    fig.tight_layout()
    return fig


def save_frame(f: Frame, out: str | Path, dpi: int = 80) -> Path:
    frame_figure(f).savefig(out, dpi=dpi)
    return Path(out)
