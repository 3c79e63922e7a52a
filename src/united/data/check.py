"""Did my data read right? Load N frames of a dataset through its experiment's data config, print a summary and
draw one frame.

    python -m united.data.check +experiment=navsim_v1 [--frames 16] [--split test] [--out data_check.png]

Any other argument is a Hydra override of the training config (``data.source.root=...``). The summary counts
frames, bad frames (their errors), agent classes, map elements, route and speed-limit coverage; the PNG shows the
cameras with the boxes and map lines projected, above the BEV (map, boxes, agent futures, ego future, route).
"""

from __future__ import annotations

import argparse
import os
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate

from united.data.schema import AGENT_CLASSES, MAP_CLASSES, Frame, SchemaError
from united.viz.frame import save_frame

CONF_DIR = Path(__file__).resolve().parents[3] / "conf"


@dataclass
class Summary:
    source: str
    split: str
    frames: int = 0
    scenes: set = field(default_factory=set)
    bad: list[str] = field(default_factory=list)
    classes: Counter = field(default_factory=Counter)
    lines: Counter = field(default_factory=Counter)
    polygons: Counter = field(default_factory=Counter)
    centerlines: int = 0
    speed_limited: int = 0
    speed_range: list[float] = field(default_factory=list)
    with_map: int = 0
    with_route: int = 0
    route_lengths: list[float] = field(default_factory=list)
    route_roadblocks: int = 0

    def add(self, f: Frame) -> None:
        self.frames += 1
        self.scenes.add(f.scene)
        self.classes.update(AGENT_CLASSES[i] for i in f.agents.labels)
        m = f.map
        if not m.available:
            return
        self.with_map += 1
        self.lines.update(MAP_CLASSES[i] for i in m.line_labels)
        self.polygons.update({k: len(v) for k, v in m.polygons.items()})
        self.centerlines += len(m.centerlines)
        limits = np.asarray(m.centerline_speed_limits, np.float64)
        known = limits[np.isfinite(limits)]
        self.speed_limited += len(known)
        self.speed_range.extend(known.tolist())
        self.route_roadblocks += len(m.route_roadblock_ids)
        if len(m.route) >= 2:
            self.with_route += 1
            self.route_lengths.append(float(np.linalg.norm(np.diff(m.route[:, :2], axis=0), axis=1).sum()))

    def text(self) -> str:
        n = max(self.frames, 1)
        speeds = f"{min(self.speed_range):.1f}-{max(self.speed_range):.1f} m/s" if self.speed_range else "none"
        rows = [
            f"source {self.source}, split '{self.split}'",
            f"frames: {self.frames} loaded from {len(self.scenes)} scenes, {len(self.bad)} bad",
            *(f"  bad: {msg}" for msg in self.bad[:5]),
            "classes: " + (", ".join(f"{c} {self.classes[c]}" for c in AGENT_CLASSES if self.classes[c]) or "none"),
            f"map: {self.with_map}/{self.frames} frames; lines "
            + ", ".join(f"{c} {self.lines[c]}" for c in MAP_CLASSES)
            + "; polygons "
            + (", ".join(f"{k} {v}" for k, v in sorted(self.polygons.items())) or "none"),
            f"route: {self.with_route}/{self.frames} frames with a route centreline"
            + (f", mean length {np.mean(self.route_lengths):.0f} m" if self.route_lengths else "")
            + f", {self.route_roadblocks / n:.1f} route roadblocks per frame",
            f"speed limits: {self.speed_limited}/{self.centerlines} centrelines, {speeds}",
        ]
        return "\n".join(rows)


def load_source(overrides: list[str]):
    """The FrameSource of the training config with ``overrides`` (the synthetic world is generated if absent)."""
    if not any(o.startswith("paths.root_dir=") for o in overrides):
        overrides = [f"paths.root_dir={os.environ.get('UNITED_ROOT', os.getcwd())}", *overrides]
    with initialize_config_dir(str(CONF_DIR), version_base="1.3"):
        cfg = compose("train", overrides=overrides)
    datamodule = instantiate(cfg.data)
    datamodule.prepare_data()
    return datamodule._build_source(), dict(datamodule.splits)


def check(
    overrides: list[str], frames: int = 16, split: str | None = None, out: str | None = "data_check.png"
) -> Summary:
    source, splits = load_source(overrides)
    split = split or splits["test"]
    summary = Summary(getattr(source, "root", source.name), split)
    shown = None
    for scene in source.scenes(split):
        for i in range(source.num_frames(scene)):
            if summary.frames + len(summary.bad) >= frames:
                break
            try:
                f = source.load_frame(scene, i, with_images=shown is None)
            except (SchemaError, OSError) as e:  # DataError is a SchemaError
                summary.bad.append(f"{scene} frame {i}: {e}")
                continue
            summary.add(f)
            shown = shown or f
    skipped = getattr(source, "skipped", 0)
    if skipped:
        summary.bad.append(f"{skipped} frames skipped at indexing (skip_bad_frames)")
    print(summary.text())
    if out and shown is not None:
        print(f"wrote {save_frame(shown, out)}")
    return summary


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=16, help="frames to load (default 16)")
    parser.add_argument("--split", default=None, help="dataset split (default: the one the test role uses)")
    parser.add_argument("--out", default="data_check.png", help="PNG of the first good frame")
    args, overrides = parser.parse_known_args(argv)
    check(overrides, args.frames, args.split, args.out)


if __name__ == "__main__":
    main()
