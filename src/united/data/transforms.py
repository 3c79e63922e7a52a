"""Camera image transforms: resize with an exactly rescaled projection, ImageNet normalisation, and an
optional train-time photometric jitter.

Pixel convention: integer pixel coordinates are pixel centres (OpenCV, and ``grid_sample`` with
``align_corners=False``). cv2.resize maps a source coordinate ``u`` to ``(u + 0.5) * s - 0.5``, so the
intrinsics are rescaled with that half-pixel term, not by ``s`` alone: a 3-D point then lands on the same
relative image position ``(u + 0.5) / W`` before and after the resize.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from united.data.schema import Cameras

IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], np.float32)


def resize_matrix(src_hw: tuple[int, int], dst_hw: tuple[int, int]) -> np.ndarray:
    """(3, 3) pixel map of cv2.resize from ``src_hw`` to ``dst_hw``: p_dst = S @ p_src (homogeneous)."""
    sy, sx = dst_hw[0] / src_hw[0], dst_hw[1] / src_hw[1]
    return np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5], [0.0, 0.0, 1.0]])


def resized_ego2img(cameras: Cameras, dst_hw: tuple[int, int]) -> np.ndarray:
    """(V, 4, 4) float32 ego -> pixel projection of the images resized to ``dst_hw``."""
    s = np.eye(4)
    s[:3, :3] = resize_matrix(cameras.image_size, dst_hw)
    return (s @ cameras.ego2img.astype(np.float64)).astype(np.float32)


def resize_images(images: np.ndarray, dst_hw: tuple[int, int]) -> np.ndarray:
    """(V, H, W, 3) uint8 -> (V, h, w, 3) uint8; area filter when shrinking (no aliasing), bilinear otherwise."""
    h, w = images.shape[1:3]
    if (h, w) == tuple(dst_hw):
        return images
    interp = cv2.INTER_AREA if dst_hw[0] <= h and dst_hw[1] <= w else cv2.INTER_LINEAR
    return np.stack([cv2.resize(im, (dst_hw[1], dst_hw[0]), interpolation=interp) for im in images])


@dataclass(frozen=True)
class PhotometricJitter:
    """Brightness, contrast and saturation factors drawn once per clip and applied to every frame and view,
    so that the temporal sequence stays consistent (SparseDrive's ``keep_consistent_seq_aug``).
    The ranges are our choice (the paper does not state its augmentation)."""

    brightness: float = 0.2
    contrast: float = 0.2
    saturation: float = 0.2

    def draw(self, rng: np.random.Generator) -> np.ndarray:
        """(3,) multiplicative factors (brightness, contrast, saturation)."""
        spread = np.array([self.brightness, self.contrast, self.saturation])
        return 1.0 + rng.uniform(-spread, spread)

    @staticmethod
    def apply(rgb: np.ndarray, factors: np.ndarray) -> np.ndarray:
        """(..., 3) float32 RGB in [0, 1] -> jittered, clipped to [0, 1]."""
        b, c, s = factors
        rgb = rgb * b
        mean = rgb.mean()
        rgb = (rgb - mean) * c + mean
        gray = rgb @ np.array([0.299, 0.587, 0.114], np.float32)
        rgb = (rgb - gray[..., None]) * s + gray[..., None]
        return np.clip(rgb, 0.0, 1.0, out=rgb)


# (3, 256) normalised value of each uint8 level per channel: normalising is then one table look-up per pixel.
_NORMALIZE_LUT = (np.arange(256, dtype=np.float32)[None] / 255.0 - IMAGENET_MEAN[:, None]) / IMAGENET_STD[:, None]


def normalize_images(images: np.ndarray, jitter: np.ndarray | None = None, out: np.ndarray | None = None) -> np.ndarray:
    """(V, H, W, 3) uint8 RGB -> (V, 3, H, W) float32 ImageNet-normalised (after the optional jitter factors),
    written into ``out`` when given."""
    channels_first = images.transpose(0, 3, 1, 2)
    out = np.empty(channels_first.shape, np.float32) if out is None else out
    if jitter is None:  # cv2.LUT on contiguous planes: ~5x np.take on the strided channels, same values
        for v, image in enumerate(images):
            for c, plane in enumerate(cv2.split(image)):
                out[v, c] = cv2.LUT(plane, _NORMALIZE_LUT[c])
        return out
    rgb = PhotometricJitter.apply(images.astype(np.float32) * (1.0 / 255.0), jitter)
    out[:] = ((rgb - IMAGENET_MEAN) / IMAGENET_STD).transpose(0, 3, 1, 2)
    return out


def denormalize_images(img: np.ndarray) -> np.ndarray:
    """Inverse of ``normalize_images`` without jitter: (..., 3, H, W) float -> (..., H, W, 3) uint8 (for plots)."""
    rgb = np.moveaxis(np.asarray(img, np.float32), -3, -1) * IMAGENET_STD + IMAGENET_MEAN
    return np.clip(np.rint(rgb * 255.0), 0, 255).astype(np.uint8)
