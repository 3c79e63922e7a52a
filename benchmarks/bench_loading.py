"""Clips loaded per second through ClipDataModule (JPEG decode + resize + normalise + targets + collate),
with num_workers 0 and 2, against a rough model step rate measured on the same machine (a timm ResNet
forward + backward over the T·V images of a clip, batch 1: only the backbone part of a training step,
so the real step rate is lower).

    python benchmarks/bench_loading.py                 # FakeSource with JPEGs on disk (+ synthetic if present)
    python benchmarks/bench_loading.py --clips 16 --batch-size 2

Image configurations: the CPU preset (6 views 96x192), the paper input (8 views 352x640) and NAVSIM-like raw
images (8 views 1080x1920 JPEGs resized to 352x640). T = n_hist + 1 = 4 frames are decoded per clip.
"""

from __future__ import annotations

import argparse
import functools
import logging
import math
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # for tests.helpers
from tests.helpers.fake_source import FakeSource  # noqa: E402
from united.data.datamodule import ClipDataModule  # noqa: E402

SCENE_FRAMES = 24
# (name, views, stored (H, W), model input (H, W), backbone, clips to time)
CONFIGS = [
    ("cpu preset 6x96x192", 6, (96, 192), (96, 192), "resnet18", 1.0),
    ("paper 8x352x640", 8, (352, 640), (352, 640), "resnet34", 1.0),
    ("raw 8x1080x1920->352x640", 8, (1080, 1920), (352, 640), "resnet34", 0.25),
]


def clips_per_second(dm: ClipDataModule, clips: int) -> float:
    """Steady-state rate: the first batch (worker start-up) is not timed."""
    dm.setup("fit")
    loader = iter(dm.train_dataloader())
    next(loader)
    start, seen = time.perf_counter(), 0
    while seen < clips:
        seen += len(next(loader)["token"])
    return seen / (time.perf_counter() - start)


@functools.cache
def model_clips_per_second(backbone: str, views: int, hw: tuple[int, int], steps: int = 2) -> float:
    """Backbone forward + backward over the T*V images of one clip per step (CPU, float32)."""
    import timm

    net = timm.create_model(backbone, pretrained=False, features_only=True)
    images = torch.randn(4 * views, 3, *hw)
    sum(f.mean() for f in net(images)).backward()  # warm-up
    start = time.perf_counter()
    for _ in range(steps):
        sum(f.mean() for f in net(images)).backward()
    return steps / (time.perf_counter() - start)


def synthetic_rate(root: Path, batch_size: int, workers: int, clips: int) -> float | None:
    try:
        from united.data.synthetic import SyntheticSource, ensure_synthetic
    except ImportError:
        return None
    ensure_synthetic(root, scenes=4, seed=0)
    return clips_per_second(ClipDataModule(SyntheticSource(root), batch_size=batch_size, num_workers=workers), clips)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--clips", type=int, default=24, help="clips timed per configuration (scaled for raw)")
    parser.add_argument("--batch-size", type=int, default=2)
    parser.add_argument("--no-model", action="store_true", help="skip the model step measurement")
    args = parser.parse_args()
    logging.basicConfig(level=logging.ERROR)
    print(f"torch threads {torch.get_num_threads()}, batch size {args.batch_size}, T = 4 frames per clip")
    print(f"{'configuration':28s} {'workers=0':>10s} {'workers=2':>10s} {'model':>8s} {'load/model (w=2)':>17s}")
    with tempfile.TemporaryDirectory() as tmp:
        for name, views, stored, hw, backbone, share in CONFIGS:
            clips = max(args.batch_size, int(args.clips * share))
            n_scenes = math.ceil((clips + args.batch_size) / (SCENE_FRAMES - 11))  # 11 = n_hist + n_future
            splits = {"train": [(f"s{k}", SCENE_FRAMES) for k in range(n_scenes)], "val": [("v0", 12)]}
            source = FakeSource(splits, num_views=views, image_hw=stored, image_dir=Path(tmp) / name.split()[0])
            rates = [
                clips_per_second(ClipDataModule(source, batch_size=args.batch_size, num_workers=w, image_hw=hw), clips)
                for w in (0, 2)
            ]
            model = (
                float("nan") if args.no_model else model_clips_per_second(backbone, views, hw, 2 if views < 8 else 1)
            )
            print(f"{name:28s} {rates[0]:10.2f} {rates[1]:10.2f} {model:8.2f} {rates[1] / model:17.1f}")
        for workers in (0, 2):
            rate = synthetic_rate(Path(tmp) / "synthetic", args.batch_size, workers, args.clips)
            print(
                f"synthetic world, workers={workers}: "
                + (f"{rate:.2f} clips/s" if rate is not None else "united.data.synthetic not available")
            )


if __name__ == "__main__":
    main()
