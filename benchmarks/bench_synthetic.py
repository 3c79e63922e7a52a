"""Frames per second of synthetic data generation (simulation + rendering + writing), one process.

Run: .venv/bin/python benchmarks/bench_synthetic.py [--scenes 2]"""

import argparse
import tempfile
import time

from united.data.synthetic.storage import DatasetSettings, generate_dataset


def measure(scenes: int, image_size: tuple[int, int], rig: str) -> float:
    settings = DatasetSettings(scenes=scenes, seed=0, rig=rig, frames=20, image_size=image_size)
    with tempfile.TemporaryDirectory() as root:
        start = time.perf_counter()
        generate_dataset(root, settings, workers=1)
        return scenes * settings.frames / (time.perf_counter() - start)


if __name__ == "__main__":
    p = argparse.ArgumentParser()
    p.add_argument("--scenes", type=int, default=2)
    args = p.parse_args()
    base = measure(args.scenes, (96, 192), "nuscenes6")
    print(f"nuscenes6 96x192 : {base:.2f} frames/s")
    for rig, size in (("navsim8", (96, 192)), ("nuscenes6", (352, 640))):
        fps = measure(args.scenes, size, rig)
        print(f"{rig} {size[0]}x{size[1]} : {fps:.2f} frames/s  (ratio to default {fps / base:.2f})")
