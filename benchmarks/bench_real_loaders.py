"""Frames per second per core of the NAVSIM and nuScenes loaders at the paper input (352x640), from fixtures with
the real stored images (NAVSIM 8 x 1920x1080, nuScenes 6 x 1600x900 JPEGs at quality 90, a smooth random texture
plus fine noise so that decoding costs about what a photo costs), optionally side by side with an earlier commit's
loaders, beside the frames/s that keep one GPU busy at the paper's batch.

Run: .venv/bin/python benchmarks/bench_real_loaders.py [--baseline <git rev>] [--rounds 2] [--step-s 1.0]

A frame = one time step of all views; a sample = one ClipDataset item (n_hist + 1 = 4 frames: decode, resize to
352x640, normalise, targets). One process, one OpenCV / torch thread ("per core"). Two orders:
* training: shuffled samples, no two sharing a frame (the image cache is off): every frame is decoded;
* stream: the dataset's order, as SceneStreamSampler hands one stream to one worker: consecutive samples share 3
  of their 4 frames (the image cache on).
``--baseline`` extracts that commit's src/ (git archive) and times it in a subprocess on the same files, alternating
with this tree for ``--rounds`` rounds; medians over the rounds are printed, the speed-up as the median of
the rounds' after / before ratios.

GPU need: the paper trains with a total batch of 64 on 8 GPUs (8 clips per GPU, Sec. 4 Implementation Details),
each clip n_hist + 1 = 4 frames through the backbone (3 history frames without gradient, then the current frame).
``--step-s`` is the assumed time of one such training step on one H100: 1.0 s by default, from the paper's 1-step
frame latency (95.6 ms, RTX 4090, batch 1): 32 frames x 95.6 ms + the current frames' backward (8 x 2 x 95.6 ms)
= 4.6 s, divided by 4 for batching and the H100 over the 4090 (an estimate, not a measurement).
"""

from __future__ import annotations

import argparse
import inspect
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PAPER_HW = (352, 640)
CLIP_FRAMES = 4  # n_hist + 1
GPU_CLIPS = 64 // 8  # paper: total batch 64 over 8 GPUs
LOADERS = {"NAVSIM": (8, (1080, 1920)), "nuScenes": (6, (900, 1600))}  # views, stored (H, W)


# ---------------------------------------------------------------- fixtures (this tree only)


def texture(hw: tuple[int, int], seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    coarse = cv2.resize(rng.integers(0, 255, (hw[0] // 40, hw[1] // 40, 3), dtype=np.uint8), hw[::-1])
    return np.clip(coarse + rng.normal(0, 12, (*hw, 3)), 0, 255).astype(np.uint8)


def retexture(root: Path, hw: tuple[int, int]) -> None:
    blobs = [cv2.imencode(".jpg", texture(hw, s), [cv2.IMWRITE_JPEG_QUALITY, 90])[1] for s in range(4)]
    for i, path in enumerate(sorted(root.rglob("*.jpg"))):
        blobs[i % 4].tofile(path)


def write_data(out: Path) -> None:
    sys.path.insert(0, str(ROOT))
    from tests.fixtures import navsim_fixture, nuscenes_fixture

    nav = navsim_fixture.write_navsim(out / "navsim", n_frames=24)
    retexture(out / "navsim" / "sensor_blobs", LOADERS["NAVSIM"][1])
    nuscenes_fixture.SCENES = {"scene-0001": 16, "scene-0002": 3}  # a longer stream than the tests need
    nuscenes_fixture.write_nuscenes(out / "nusc", image_hw=LOADERS["nuScenes"][1])
    retexture(out / "nusc" / "samples", LOADERS["nuScenes"][1])
    (out / "meta.json").write_text(json.dumps({"maps": str(nav["maps"]), "version": nuscenes_fixture.VERSION}))


# ---------------------------------------------------------------- measurement (this tree or the baseline's src/)


def dataset(name: str, data: Path, cache: int | None):
    """(ClipDataset at the paper input, its source); ``cache`` None = the baseline's loader (no such options)."""
    from united.data.clips import ClipDataset
    from united.data.navsim import NavsimSource
    from united.data.nuscenes import NuScenesSource

    opts = {} if cache is None else {"image_hw": PAPER_HW, "image_cache": cache}
    meta = json.loads((data / "meta.json").read_text())
    if name == "NAVSIM":
        src = NavsimSource(str(data / "navsim"), split_logs={"train": "mini"}, maps_root=meta["maps"], **opts)
        return ClipDataset(src, "train", n_hist=3, n_future=8, image_hw=PAPER_HW), src
    src = NuScenesSource(str(data / "nusc"), version=meta["version"], **opts)
    return ClipDataset(src, "tiny_train", n_hist=3, n_future=0, image_hw=PAPER_HW), src


def loader_rate(name: str, data: Path, order: str, new: bool) -> dict:
    """Frames/s and images decoded per sample over every sample of the fixture split, in ``order``."""
    clips, src = dataset(name, data, (0 if order == "training" else 32) if new else None)
    indices = np.random.default_rng(0).permutation(len(clips)) if order == "training" else range(len(clips))
    clips.source.load_frame(*clips.windows[0], with_images=False)  # logs, maps: read once, not timed
    return timed(clips, indices, src.images if new else None, LOADERS[name][0])


def timed(clips, indices, reader, views: int) -> dict:
    """Frames per CPU-second of this process (what one core delivers, whatever else runs on the machine) and per
    wall-clock second, and the images decoded per sample (the baseline has no counter: every image)."""
    wall, cpu = time.perf_counter(), time.process_time()
    for i in indices:
        clips[int(i)]
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    frames = CLIP_FRAMES * len(indices)
    decoded = reader.decodes if reader is not None else CLIP_FRAMES * views * len(indices)
    return {"fps": frames / cpu, "wall_fps": frames / wall, "images_per_sample": decoded / len(indices)}


def decode_ms(data: Path) -> dict:
    """CPU ms per image: the baseline's path (full decode + INTER_AREA), this tree's (DCT 1/2 + bilinear), and the
    1/8 decode, which is entropy decoding alone (its IDCT is the DC term): the floor DCT scaling cannot lower."""
    out = {}
    for name, (_, hw) in LOADERS.items():
        buf = np.fromfile(next((data / ("navsim" if name == "NAVSIM" else "nusc")).rglob("*.jpg")), np.uint8)
        ways = {
            "full decode + area resize": lambda: cv2.resize(
                cv2.imdecode(buf, cv2.IMREAD_COLOR), PAPER_HW[::-1], interpolation=cv2.INTER_AREA
            ),
            "1/2 decode + bilinear": lambda: cv2.resize(
                cv2.imdecode(buf, cv2.IMREAD_REDUCED_COLOR_2), PAPER_HW[::-1], interpolation=cv2.INTER_LINEAR
            ),
            "1/8 decode (entropy floor)": lambda: cv2.imdecode(buf, cv2.IMREAD_REDUCED_COLOR_8),
        }
        for way, fn in ways.items():
            fn()
            start = time.process_time()
            for _ in range(10):
                fn()
            out[f"{name} {hw[1]}x{hw[0]}: {way}"] = (time.process_time() - start) * 100
    return out


def measure(data: Path) -> dict:
    import torch

    cv2.setNumThreads(1)
    torch.set_num_threads(1)
    from united.data.navsim import NavsimSource

    new = "image_hw" in inspect.signature(NavsimSource).parameters
    result = {
        f"{name}|{order}": loader_rate(name, data, order, new) for name in LOADERS for order in ("training", "stream")
    }
    if new and torch.cuda.is_available():
        result["NAVSIM|training, decode_device=cuda"] = cuda_rate(data)
    return {"loaders": result, "decode_ms": decode_ms(data) if new else {}}


def cuda_rate(data: Path) -> dict:
    clips, src = dataset("NAVSIM", data, 0)
    src.images = type(src.images)(PAPER_HW, 0, "cuda")
    clips[0]  # CUDA context, nvJPEG handles: not timed
    src.images.decodes = 0
    return timed(clips, range(len(clips)), src.images, LOADERS["NAVSIM"][0])


def run(data: Path, src_dir: Path | None) -> dict:
    """``measure`` in a fresh process, with ``src_dir`` (a baseline's src/) first on the path when given."""
    env = dict(os.environ, **({"PYTHONPATH": str(src_dir)} if src_dir else {}))
    proc = subprocess.run(
        [sys.executable, __file__, "--measure", str(data)], env=env, check=True, capture_output=True, text=True
    )
    return json.loads(proc.stdout.strip().splitlines()[-1])


def median(runs: list[dict]) -> dict:
    """Per loader and order, the median over rounds of each figure."""
    return {
        k: {f: float(np.median([r["loaders"][k][f] for r in runs])) for f in v} for k, v in runs[0]["loaders"].items()
    }


def speedups(runs: dict) -> dict:
    """Median over rounds of after / before frames per CPU-second, each round's pair measured back to back."""
    return (
        {
            k: float(
                np.median(
                    [a["loaders"][k]["fps"] / b["loaders"][k]["fps"] for a, b in zip(runs["after"], runs["before"])]
                )
            )
            for k in runs["before"][0]["loaders"]
        }
        if runs["before"]
        else {}
    )


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--baseline", default=None, help="git revision whose loaders are timed side by side")
    parser.add_argument("--rounds", type=int, default=2, help="alternating rounds (baseline, this tree)")
    parser.add_argument("--step-s", type=float, default=1.0, help="assumed GPU training-step time of 8 clips (s)")
    parser.add_argument("--measure", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.measure:
        print(json.dumps(measure(args.measure)))
        return
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        write_data(tmp / "data")
        old_src = None
        if args.baseline:
            archive = subprocess.run(
                ["git", "-C", str(ROOT), "archive", args.baseline, "src"], check=True, capture_output=True
            )
            subprocess.run(["tar", "-x", "-C", str(tmp)], input=archive.stdout, check=True)
            old_src = tmp / "src"
        runs = {"before": [], "after": []}
        for _ in range(args.rounds):
            if old_src:
                runs["before"].append(run(tmp / "data", old_src))
            runs["after"].append(run(tmp / "data", None))
    report(runs, args)


def report(runs: dict, args) -> None:
    after, ratio = median(runs["after"]), speedups(runs)
    before = median(runs["before"]) if runs["before"] else {}
    need = GPU_CLIPS * CLIP_FRAMES / args.step_s
    print(
        f"paper input {PAPER_HW[1]}x{PAPER_HW[0]}, 1 thread, medians of {args.rounds} rounds"
        + (f", before = {args.baseline}" if before else "")
    )
    print(
        f"GPU need: {GPU_CLIPS} clips x {CLIP_FRAMES} frames per step / {args.step_s:g} s assumed step "
        f"= {need:.0f} frames/s per GPU"
    )
    print(
        "| loader | order | frames/CPU-s before | after | speed-up | wall frames/s before / after "
        "| images decoded per sample before / after | cores per GPU before / after |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for key, a in after.items():
        name, order = key.split("|")
        b = before.get(key, {})

        def pair(field: str, fmt: str, f=lambda v: v) -> str:
            return f"{format(f(b[field]), fmt) if b else '-'} / {format(f(a[field]), fmt)}"

        cells = [
            f"{b['fps']:.2f}" if b else "-",
            f"{a['fps']:.2f}",
            f"{ratio[key]:.2f}x" if key in ratio else "-",
            pair("wall_fps", ".2f"),
            pair("images_per_sample", ".1f"),
            pair("fps", ".1f", lambda v: need / v),
        ]
        print(f"| {name} | {order} | " + " | ".join(cells) + " |")
    print("CPU ms per image (1 thread), this tree's run:")
    for way, ms in runs["after"][-1]["decode_ms"].items():
        print(f"  {way}: {ms:.1f}")


if __name__ == "__main__":
    main()
