"""Draw one stored frame: the camera grid above a BEV plot of map, agents (+ futures), ego future and route."""

from __future__ import annotations

from pathlib import Path

from united.data.synthetic.storage import SyntheticSource
from united.viz.frame import save_frame


def show_frame(root: str, out: str, scene: str | None = None, frame: int = 0) -> Path:
    source = SyntheticSource(root)
    scene = scene or next(s for split in ("train", "val", "test") for s in source.scenes(split))
    return save_frame(source.load_frame(scene, frame), out, dpi=90)
