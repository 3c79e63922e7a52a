"""Frames (and 4-frame clips) per second of the real-dataset loaders on fixtures with the real image sizes.

NAVSIM: 8 x 1920x1080 JPEGs; nuScenes: 6 x 1600x900; Bench2Drive: 6 x 1600x900 (JPEG quality 20 as its
writer). Images are a smooth random texture plus fine noise, so decoding costs about what a photo costs.
Run: .venv/bin/python benchmarks/bench_real_loaders.py
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from tests.fixtures import b2d_fixture, navsim_fixture, nuscenes_fixture  # noqa: E402
from united.data.bench2drive import Bench2DriveSource  # noqa: E402
from united.data.navsim import NavsimSource  # noqa: E402
from united.data.nuscenes import NuScenesSource  # noqa: E402

CLIP_LEN = 4  # n_hist + 1 frames per clip


def texture(hw: tuple[int, int], seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    coarse = cv2.resize(rng.integers(0, 255, (hw[0] // 40, hw[1] // 40, 3), dtype=np.uint8), hw[::-1])
    return np.clip(coarse + rng.normal(0, 12, (*hw, 3)), 0, 255).astype(np.uint8)


def retexture(root: Path, hw: tuple[int, int], quality: int) -> None:
    imgs = [texture(hw, s) for s in range(4)]
    for i, path in enumerate(sorted(root.rglob("*.jpg"))):
        cv2.imwrite(str(path), imgs[i % 4], [cv2.IMWRITE_JPEG_QUALITY, quality])


def main() -> None:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        nav = navsim_fixture.write_navsim(tmp / "navsim")
        retexture(tmp / "navsim" / "sensor_blobs", (1080, 1920), 90)
        src = NavsimSource(str(nav["root"]), split_logs={"train": "mini"}, maps_root=str(nav["maps"]))
        # NAVSIM scenes expose 4 frames; serve window indices 0..13 for the timing
        rows.append(("NAVSIM (8 x 1920x1080, + GPKG map)", src, src.scenes("train")[0], 14))
        nuscenes_fixture.write_nuscenes(tmp / "nusc", image_hw=(900, 1600))
        retexture(tmp / "nusc" / "samples", (900, 1600), 90)
        src = NuScenesSource(str(tmp / "nusc"), version=nuscenes_fixture.VERSION)
        rows.append(("nuScenes (6 x 1600x900, + map expansion)", src, "scene-0001", 5))
        b2d_fixture.write_clip(tmp / "b2d")
        b2d_fixture.write_town_map(tmp / "b2d")
        retexture(tmp / "b2d" / "v1", (900, 1600), 20)
        src = Bench2DriveSource(str(tmp / "b2d"), maps_root=str(tmp / "b2d" / "maps"))
        rows.append(("Bench2Drive (6 x 1600x900 q20, + town map)", src, src.scenes("all")[0], 9))
        print("| loader | frames/s with images | clips/s (4 frames) | frames/s without images | ratio |")
        print("|---|---|---|---|---|")
        for name, source, scene, n in rows:
            fast = rate(source, scene, n, with_images=False, repeat=5)
            slow = rate(source, scene, n, with_images=True, repeat=1)
            print(f"| {name} | {slow:.2f} | {slow / CLIP_LEN:.2f} | {fast:.1f} | {fast / slow:.1f}x |")


def rate(source, scene: str, n: int, with_images: bool, repeat: int) -> float:
    """Frames per second over the ``n`` frames ``scene`` serves, after one warm-up load (caches)."""
    source.load_frame(scene, 0, with_images)
    t = time.perf_counter()
    for _ in range(repeat):
        for i in range(n):
            source.load_frame(scene, i, with_images)
    return repeat * n / (time.perf_counter() - t)


if __name__ == "__main__":
    main()
