"""Inference latency of UniTeD at the paper-scale preset (ResNet-34, 8 views, 900/100/24 anchors, 6 blocks).

Measures, with torch.inference_mode, warm-up runs and the median of several runs:
  backbone + FPN per frame (all views), one Spatial Deformable Attention call (agent queries), one denoising
  step (all decoders), and the end-to-end frame latency of `model.predict` for 1, 2 and 5 DDIM steps.
End to end: every timed call is `model.predict(frame, memory)` on the same prepared frame (built before the
timing; not a scene start) with a full memory queue, so it includes the backbone (image features computed
once per call, as in real inference), the memory read, every denoising step, ARS and the memory push. The
1/2/5-step runs are interleaved (one run of each per round, the order rotated every round) so machine load
affects them alike; the ratios t(2)/t(1), t(5)/t(1) are those of the medians of this one measurement.
Image features are reused by every step, so an extra step costs only the decoder: t(n)/t(1) falls below the
paper's ratios (RTX 4090) where the backbone dominates, as at the paper's 640x352 input.

    .venv/bin/python benchmarks/bench_model.py --image-hw 176 320 --repeats 5
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

import numpy as np
import torch

from united.model.united import UniTeD

PAPER_MS = {1: 95.6, 2: 155.3, 5: 341.5}  # UniTeD paper, RTX 4090, frame latency per number of steps


def synthetic_anchors(rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Anchor priors with the paper's counts and plausible magnitudes (their values do not change the cost)."""
    n_a, n_m, n_p = 900, 100, 24
    agent = np.zeros((n_a, 11), np.float32)
    agent[:, :2] = rng.uniform(-50, 50, (n_a, 2))
    agent[:, 3:6] = np.log([2.0, 4.5, 1.6])
    agent[:, 7] = 1.0  # cos yaw
    centres = rng.uniform(-30, 30, (n_m, 1, 2))
    line = np.stack([np.zeros(20), np.linspace(-4, 4, 20)], -1)[None]
    plan = np.cumsum(np.tile([[5.0, 0.0]], (n_p, 8, 1)) + rng.normal(0, 0.5, (n_p, 8, 2)), axis=1)
    return {"agent": agent, "map": (centres + line).astype(np.float32), "plan": plan.astype(np.float32)}


def camera_rig(num_views: int, hw: tuple[int, int]) -> torch.Tensor:
    """(V, 4, 4) ego->pixel for cameras at 1.5 m height spread evenly in yaw, 70 deg horizontal FOV."""
    h, w = hw
    f = w / 2 / math.tan(math.radians(35))
    k = torch.tensor([[f, 0, w / 2, 0], [0, f, h / 2, 0], [0, 0, 1, 0], [0, 0, 0, 1]], dtype=torch.float64)
    mats = []
    for i in range(num_views):
        c, s = math.cos(2 * math.pi * i / num_views), math.sin(2 * math.pi * i / num_views)
        cam2ego = torch.eye(4, dtype=torch.float64)
        cam2ego[:3, :3] = torch.tensor([[s, 0, c], [-c, 0, s], [0, -1, 0]], dtype=torch.float64)
        cam2ego[2, 3] = 1.5
        mats.append(k @ torch.linalg.inv(cam2ego))
    return torch.stack(mats).float()


def make_batch(num_views: int, hw: tuple[int, int], frame: int) -> dict:
    h, w = hw
    g = torch.Generator().manual_seed(frame)
    pose = torch.eye(4, dtype=torch.float64)
    pose[0, 3] = 2.5 * frame  # driving forward at 5 m/s
    return {"img": torch.randn(1, 1, num_views, 3, h, w, generator=g),
            "ego2img": camera_rig(num_views, hw)[None, None], "image_hw": hw,
            "ego2global": pose[None, None], "timestamp": torch.tensor([[0.5 * frame]], dtype=torch.float64),
            "frame_valid": torch.ones(1, 1, dtype=torch.bool), "scene_start": torch.tensor([frame == 0]),
            "command": torch.tensor([1]), "ego_status": torch.tensor([[5.0, 0.0, 0.0, 0.0]])}


def median_ms(name: str, fn, warmup: int, repeats: int) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append((time.perf_counter() - start) * 1e3)
    print(f"  {name}: runs {', '.join(f'{t:.0f}' for t in times)} ms", flush=True)  # progress on slow CPUs
    return statistics.median(times)


def end_to_end_ms(model: UniTeD, frame: dict, memory, steps: tuple[int, ...], warmup: int,
                  repeats: int) -> dict[int, float]:
    """Median ms of ``model.predict(frame, memory)`` per number of DDIM steps; rounds interleave the step counts
    (order rotated each round). The memory queue is full, so each call reads and pushes the same amount."""
    def one(n: int) -> float:
        model.diffusion.set_timesteps(n)  # outside the timed region
        start = time.perf_counter()
        model.predict(frame, memory)
        return (time.perf_counter() - start) * 1e3

    for _ in range(warmup):
        for n in steps:
            one(n)
    times: dict[int, list[float]] = {n: [] for n in steps}
    for r in range(repeats):
        order = steps[r % len(steps):] + steps[:r % len(steps)]
        for n in order:
            times[n].append(one(n))
        print(f"  end-to-end round {r + 1}: " + ", ".join(f"{n} steps {times[n][-1]:.0f}" for n in steps) + " ms",
              flush=True)
    per_round = {n: [t / t1 for t, t1 in zip(times[n], times[steps[0]])] for n in steps[1:]}
    print("  per-round ratios (median): " + ", ".join(f"t({n})/t({steps[0]}) {statistics.median(r):.2f}"
                                                      for n, r in per_round.items()), flush=True)
    return {n: statistics.median(v) for n, v in times.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--image-hw", type=int, nargs=2, default=(352, 640), metavar=("H", "W"))
    parser.add_argument("--warmup", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=None, help="torch.set_num_threads (default: torch's)")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    hw = tuple(args.image_hw)
    model = UniTeD.from_preset("paper", anchors=synthetic_anchors(np.random.default_rng(0)), image_hw=hw).eval()
    views = model.num_views
    counts = {t: model.num_anchors(t) for t in model.tasks}
    print(f"UniTeD paper preset: {views} views at {hw[0]}x{hw[1]}, anchors {counts}, "
          f"{sum(p.numel() for p in model.parameters()) / 1e6:.1f} M parameters, {torch.get_num_threads()} threads")

    results = {}
    with torch.inference_mode():
        memory, frame_id = model.new_memory(), iter(range(10 ** 6))

        def predict_frame():  # one streaming frame; the queue fills after the first frames
            model.predict(make_batch(views, hw, next(frame_id)), memory)

        batch = make_batch(views, hw, 0)
        results["backbone + FPN / frame"] = median_ms("backbone", lambda: model.extract(batch["img"]),
                                                      args.warmup, args.repeats)
        feats = model.extract(batch["img"])[0]
        frame = model.frame_inputs(batch, feats, 0)
        model.diffusion.set_timesteps(2)
        for _ in range(model.queue_len):
            predict_frame()
        current = make_batch(views, hw, model.queue_len)  # the frame after the queue-filling ones (prepared once)
        readout = memory.read(current["ego2global"][:, -1], current["timestamp"][:, -1])  # full history
        x = {k: model.prior(k)[None] for k in model.tasks}
        t = torch.full((1,), model.diffusion.infer_start)
        results["decoder / denoising step"] = median_ms("decoder step", lambda: model.decode_pass(x, t, frame, readout),
                                                        args.warmup, args.repeats)
        spatial = model.decoders[0].blocks[0].spatial_attn
        q = torch.randn(1, counts["agent"], model.dim)
        centres = model.anchor("agent")[None, :, :3]  # (1, Na, 3)
        boxes7 = torch.cat([centres, torch.tensor([4.5, 2.0, 1.6, 0.0]).expand(1, counts["agent"], 4)], -1)
        kp = spatial.keypoints["agent"](boxes7, q)  # (1, Na, 7 + learnable, 3)
        results[f"spatial attn, {counts['agent']} agent queries x {kp.shape[2]} kp"] = median_ms(
            "spatial attn", lambda: spatial.deform(q, [kp], frame["views"]), args.warmup, args.repeats)
        results.update(end_to_end_ms(model, current, memory, (1, 2, 5), args.warmup, args.repeats))

    print(f"\n| quantity | CPU ms (median of {args.repeats}) |\n|---|---|")
    for name, ms in results.items():
        label = f"end-to-end frame latency, {name} step{'s' if name > 1 else ''}" if isinstance(name, int) else name
        print(f"| {label} | {ms:.1f} |")
    print("\n| ratio | ours (CPU) | paper (RTX 4090) |\n|---|---|---|")
    for n in (2, 5):
        print(f"| t({n})/t(1) | {results[n] / results[1]:.2f} | {PAPER_MS[n] / PAPER_MS[1]:.2f} |")


if __name__ == "__main__":
    main()
