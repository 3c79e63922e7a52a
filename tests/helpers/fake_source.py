"""An in-memory FrameSource of small frames whose every value is known, for the data tests and the
loading benchmark.

Scene k, frame i: the ego drives straight at ``speed`` along a scene heading of 0.3·k rad; each view's
image is one flat colour ``image_value(i, v)`` (so tests can tell frames and views apart after
normalisation) unless ``image_dir`` is given, in which case textured JPEGs are written there once and
decoded on every load (the benchmark's realistic path). Agents and map elements are fixed in the ego frame
(``AGENTS``, ``map_lines()``), chosen to straddle the default ranges.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from united.data.geometry import pose_matrix
from united.data.schema import (
    AGENT_FUTURE_STEPS,
    EGO_FUTURE_STEPS,
    FRAME_DT,
    MAP_CLASSES,
    PATH_POINTS,
    PATH_SPACING_M,
    SPEED_STEPS,
    Agents,
    Cameras,
    Command,
    EgoFuture,
    EgoState,
    Frame,
    MapData,
)

# (x, y, label, track id) in every frame's ego frame; the last two lie outside a +-50 m perception range.
AGENTS = ((10.0, 2.0, 0, 100), (-20.0, 5.0, 5, 101), (30.0, -10.0, 7, 102), (70.0, 0.0, 1, 103), (0.0, -60.0, 0, 104))
DIVIDER, CROSSING, BOUNDARY = (MAP_CLASSES.index(c) for c in ("lane_divider", "ped_crossing", "road_boundary"))


def image_value(index: int, view: int) -> int:
    """The flat uint8 value of view ``view`` of frame ``index``."""
    return (10 * index + 40 * view + 7) % 256


def map_lines() -> tuple[list[np.ndarray], np.ndarray]:
    """Map elements against a (-30, 30, -15, 15) BEV range: a divider crossing both x bounds, a boundary
    entirely outside, a crossing cut by y = -15, a crossing fully inside, a boundary fully inside."""
    lines = [
        np.array([[-40.0, 3.0], [0.0, 3.0], [40.0, 3.0]]),
        np.array([[-10.0, -20.0], [10.0, -20.0]]),
        np.array([[5.0, -20.0], [10.0, -20.0], [10.0, -5.0], [5.0, -5.0], [5.0, -20.0]]),
        np.array([[12.0, -2.0], [16.0, -2.0], [16.0, 2.0], [12.0, 2.0], [12.0, -2.0]]),
        np.array([[-5.0, 8.0], [5.0, 9.0], [15.0, 12.0]]),
    ]
    return lines, np.array([DIVIDER, BOUNDARY, CROSSING, CROSSING, BOUNDARY], np.int64)


def camera_rig(num_views: int, image_hw: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Intrinsics (V,3,3) and cam2ego (V,4,4): views spread evenly in yaw, 1.5 m up, OpenCV axes."""
    h, w = image_hw
    k = np.array([[w / 2, 0, (w - 1) / 2], [0, w / 2, (h - 1) / 2], [0, 0, 1]], np.float32)
    ego_from_cv = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], np.float64)  # cv x,y,z -> ego -y,-z,x
    cam2ego = np.stack([pose_matrix(0.0, 0.0, 2 * np.pi * v / num_views, z=1.5) for v in range(num_views)])
    cam2ego[:, :3, :3] = cam2ego[:, :3, :3] @ ego_from_cv
    return np.repeat(k[None], num_views, 0), cam2ego.astype(np.float32)


class FakeSource:
    """``splits`` maps a split name to [(scene, num_frames)]; ``bad_frames`` (scene, index) pairs raise
    FileNotFoundError naming a file, like a real source with a missing file."""

    name = "fake"

    def __init__(
        self,
        splits: dict[str, list[tuple[str, int]]],
        num_views: int = 2,
        image_hw: tuple[int, int] = (24, 48),
        speed: float = 4.0,
        agents=AGENTS,
        image_dir: str | Path | None = None,
        bad_frames=(),
        root: str = "memory://fake",
    ):
        self.splits = {name: list(scenes) for name, scenes in splits.items()}
        self.lengths = {scene: n for scenes in self.splits.values() for scene, n in scenes}
        self.scene_number = {scene: k for k, scene in enumerate(self.lengths)}
        self.num_views, self.image_hw, self.speed, self.agents = num_views, tuple(image_hw), speed, agents
        self.bad_frames, self.root = set(bad_frames), str(image_dir or root)
        self.image_dir = Path(image_dir) if image_dir is not None else None
        self.intrinsics, self.cam2ego = camera_rig(num_views, self.image_hw)
        self.loads = 0
        if self.image_dir is not None:
            self._write_jpegs()

    def scenes(self, split: str) -> list[str]:
        return [scene for scene, _ in self.splits.get(split, [])]

    def num_frames(self, scene: str) -> int:
        return self.lengths[scene]

    def load_frame(self, scene: str, index: int, with_images: bool = True) -> Frame:
        if (scene, index) in self.bad_frames:
            raise FileNotFoundError(f"{self.root}/{scene}/{index:04d}.npz: no such file")
        self.loads += 1
        k = self.scene_number[scene]
        return Frame(
            token=f"{scene}-{index:03d}",
            scene=scene,
            index=index,
            timestamp=100.0 * k + FRAME_DT * index,
            cameras=self._cameras(scene, index, with_images),
            ego=self._ego(k, index),
            agents=self._agents(),
            map=MapData(*map_lines()),
            ego_future=self._ego_future(self.lengths[scene] - 1 - index),
        ).validate(self.root)

    def _image_path(self, scene: str, index: int, view: int) -> Path:
        return self.image_dir / scene / f"{index:04d}_{view}.jpg"

    def _write_jpegs(self) -> None:
        rng = np.random.default_rng(0)
        h, w = self.image_hw
        for scene, n in self.lengths.items():
            (self.image_dir / scene).mkdir(parents=True, exist_ok=True)
            for index in range(n):
                for view in range(self.num_views):
                    noise = cv2.GaussianBlur(rng.integers(0, 256, (h, w, 3), dtype=np.uint8), (5, 5), 0)
                    cv2.imwrite(str(self._image_path(scene, index, view)), noise, [cv2.IMWRITE_JPEG_QUALITY, 90])

    def _cameras(self, scene: str, index: int, with_images: bool) -> Cameras:
        images = None
        if with_images and self.image_dir is not None:
            images = np.stack(
                [cv2.imread(str(self._image_path(scene, index, v)))[..., ::-1] for v in range(self.num_views)]
            )
        elif with_images:
            values = np.array([image_value(index, v) for v in range(self.num_views)], np.uint8)
            images = np.broadcast_to(values[:, None, None, None], (self.num_views, *self.image_hw, 3)).copy()
        names = tuple(f"cam{v}" for v in range(self.num_views))
        return Cameras(names, self.intrinsics, self.cam2ego, self.image_hw, images)

    def _ego(self, k: int, index: int) -> EgoState:
        yaw = 0.3 * k
        dist = self.speed * FRAME_DT * index
        pose = pose_matrix(1000.0 * k + dist * np.cos(yaw), dist * np.sin(yaw), yaw)
        return EgoState(pose, np.array([self.speed, 0.0]), np.zeros(2), Command.STRAIGHT)

    def _agents(self) -> Agents:
        n = len(self.agents)
        xy = np.array([a[:2] for a in self.agents], np.float32).reshape(n, 2)
        boxes = np.concatenate([xy, np.tile(np.array([[0.8, 4.5, 2.0, 1.6, 0.1]], np.float32), (n, 1))], 1)
        steps = np.arange(1, AGENT_FUTURE_STEPS + 1, dtype=np.float32)[None, :, None]
        future = xy[:, None] + steps * np.array([1.0, 0.0], np.float32)  # 2 m/s along +x
        valid = np.ones((n, AGENT_FUTURE_STEPS), bool)
        valid[:, -2:] = np.arange(n)[:, None] % 2 == 1  # odd agents leave the log early
        return Agents(
            boxes,
            np.tile(np.array([[2.0, 0.0]], np.float32), (n, 1)),
            np.array([a[2] for a in self.agents], np.int64),
            np.array([a[3] for a in self.agents], np.int64),
            future.astype(np.float32),
            valid,
        )

    def _ego_future(self, frames_left: int) -> EgoFuture:
        t = FRAME_DT * np.arange(1, EGO_FUTURE_STEPS + 1)
        poses = np.stack([self.speed * t, np.zeros_like(t), np.zeros_like(t)], 1)
        path_s = PATH_SPACING_M * np.arange(1, PATH_POINTS + 1)
        path = np.stack([path_s, np.zeros_like(path_s)], 1)
        travelled = self.speed * FRAME_DT * frames_left
        return EgoFuture(
            poses.astype(np.float32),
            np.arange(1, EGO_FUTURE_STEPS + 1) <= frames_left,
            path.astype(np.float32),
            path_s <= travelled,
            np.full(SPEED_STEPS, self.speed, np.float32),
            np.arange(1, SPEED_STEPS + 1) <= frames_left,
        )
