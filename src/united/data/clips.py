"""ClipDataset: windows of n_hist history frames + the current frame (+ n_future future frames for the
metrics) over any FrameSource, turned into the per-sample dict of the batch contract (see ``batch.py``).

Window rule (NAVSIM's: full history, the token is the current frame's): every frame index i of a scene with
i >= n_hist and i + n_future < num_frames. Windows are stored in (scene, frame) order, so the samples of a
scene are contiguous and in time order (the streaming samplers rely on it).
"""

from __future__ import annotations

import logging

import numpy as np
from torch.utils.data import Dataset

from united.data.schema import Clip, Frame, FrameSource, SchemaError
from united.data.targets import TargetBuilder
from united.data.transforms import PhotometricJitter, normalize_images, resize_images, resized_ego2img

log = logging.getLogger(__name__)


def source_root(source: FrameSource) -> str:
    """The source's location for messages (its ``root`` when it has one)."""
    return str(getattr(source, "root", getattr(source, "name", type(source).__name__)))


class ClipDataset(Dataset):
    """Per-sample dicts of the batch contract for one split of ``source``.

    ``image_hw=None`` keeps the stored image size. ``with_images=False`` leaves out ``img`` (``ego2img`` is
    still given) for passes that only need targets. ``augment`` turns on the photometric jitter (train only), drawn
    from (seed, epoch, sample): a sample's jitter does not depend on the loader's workers or on a resume.
    ``bev_range`` / ``perception_range`` are (x_min, x_max, y_min, y_max) in metres in the ego frame."""

    def __init__(
        self,
        source: FrameSource,
        split: str,
        n_hist: int = 3,
        n_future: int = 8,
        image_hw: tuple[int, int] | None = None,
        bev_range: tuple[float, float, float, float] = (-30.0, 30.0, -15.0, 15.0),
        perception_range: tuple[float, float, float, float] = (-50.0, 50.0, -50.0, 50.0),
        max_agents: int = 64,
        max_map: int = 64,
        with_images: bool = True,
        augment: bool = False,
        seed: int = 0,
    ):
        if n_hist < 0 or n_future < 0:
            raise ValueError(f"n_hist and n_future must be >= 0, got n_hist={n_hist}, n_future={n_future}")
        self.source, self.split, self.n_hist, self.n_future = source, split, n_hist, n_future
        self.image_hw = tuple(image_hw) if image_hw is not None else None
        self.with_images, self.augment = with_images, augment
        self.targets = TargetBuilder(bev_range, perception_range, max_agents, max_map)
        self.jitter = PhotometricJitter()
        self.seed = seed
        self.windows, self.scene_lengths = self._build_windows()

    @property
    def window_length(self) -> int:
        return self.n_hist + 1 + self.n_future

    def _build_windows(self) -> tuple[list[tuple[str, int]], list[tuple[str, int]]]:
        """(scene, current index) per sample, and (scene, number of samples) per kept scene, in order."""
        windows, lengths, short = [], [], []
        scenes = self.source.scenes(self.split)
        for scene in scenes:
            n = self.source.num_frames(scene)
            if n < self.window_length:
                short.append(scene)
                continue
            windows += [(scene, i) for i in range(self.n_hist, n - self.n_future)]
            lengths.append((scene, n - self.n_future - self.n_hist))
        where = f"source {source_root(self.source)!r}, split {self.split!r}"
        if short:
            log.warning(
                "%s: skipped %d of %d scenes shorter than the window (n_hist=%d + 1 + n_future=%d = %d frames)",
                where,
                len(short),
                len(scenes),
                self.n_hist,
                self.n_future,
                self.window_length,
            )
        if not windows:
            raise ValueError(
                f"{where}: no clip window: {len(scenes)} scenes, none with at least n_hist="
                f"{self.n_hist} + 1 + n_future={self.n_future} = {self.window_length} frames"
            )
        return windows, lengths

    def __len__(self) -> int:
        return len(self.windows)

    def scene_start(self, i: int) -> bool:
        """True for the first evaluated frame of its scene (streaming memory resets there)."""
        return self.windows[i][1] == self.n_hist

    def get_clip(self, i: int, with_images: bool = False) -> Clip:
        """The schema Clip of sample ``i`` (history, current, future frames) for the metrics."""
        scene, index = self.windows[i]
        load = self.source.load_frame
        return Clip(
            history=[load(scene, j, with_images) for j in range(index - self.n_hist, index)],
            current=load(scene, index, with_images),
            future=[load(scene, j, False) for j in range(index + 1, index + 1 + self.n_future)],
        )

    def __getitem__(self, key: int | tuple[int, int]) -> dict:
        """``key``: a sample index, or (epoch, sample index) as the train sampler gives them (for the jitter)."""
        epoch, i = key if isinstance(key, tuple) else (0, key)
        scene, index = self.windows[i]
        frames = [self.source.load_frame(scene, j, self.with_images) for j in range(index - self.n_hist, index + 1)]
        current = frames[-1]
        jitter = self.jitter.draw(np.random.default_rng((self.seed, epoch, i))) if self.augment else None
        return {
            **self._frame_inputs(frames, jitter),
            **self.targets(current),
            "frame_valid": np.ones(len(frames), bool),  # windows always hold the full history
            "scene_start": self.scene_start(i),
            "token": current.token,
            "scene": current.scene,
            "sample_index": i,
        }

    def _frame_inputs(self, frames: list[Frame], jitter: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """img (T,V,3,H,W), ego2img (T,V,4,4), ego2global (T,4,4), timestamp (T,), image_hw."""
        hw = self.image_hw or tuple(frames[-1].cameras.image_size)
        out = {
            "ego2img": np.stack([resized_ego2img(f.cameras, hw) for f in frames]),
            "ego2global": np.stack([f.ego.ego2global for f in frames]).astype(np.float64),
            "timestamp": np.array([f.timestamp for f in frames], np.float64),
            "image_hw": hw,
        }
        if self.with_images:
            img = np.empty((len(frames), frames[-1].cameras.num_views, 3, *hw), np.float32)  # (T, V, 3, H, W)
            for t, frame in enumerate(frames):
                normalize_images(resize_images(self._images(frame), hw), jitter, out=img[t])
            out["img"] = img
        return out

    def _images(self, frame: Frame) -> np.ndarray:
        if frame.cameras.images is None:
            raise SchemaError(
                f"frame {frame.token} of {source_root(self.source)!r}: 'cameras.images' is None "
                "although images were requested (with_images=True)"
            )
        return frame.cameras.images
