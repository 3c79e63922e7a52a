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

Decoder efficiency: the step's FLOPs (torch.utils.flop_counter), the fp32 matmul peak of this machine (a 2048^2
matmul in the same run), and the matmul ops' own share (profiler self time of addmm / mm / bmm / SDPA against
their FLOPs). `--baseline REV` builds the model package of git revision REV beside the working tree's (same seed,
same inputs) and times the two decoder steps interleaved, round by round, with the end-to-end rounds of both. The
backbone is timed in the same rounds as the decoder steps, so the step / backbone ratio is per round.

    .venv/bin/python benchmarks/bench_model.py --image-hw 176 320 --repeats 5
    .venv/bin/python benchmarks/bench_model.py --baseline HEAD~1 --repeats 5
"""

from __future__ import annotations

import argparse
import importlib
import math
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from united.model.united import UniTeD
from united.utils.instantiate import build_network

ROOT = Path(__file__).resolve().parents[1]
MATMUL_OPS = (
    "addmm",
    "mm",
    "bmm",
    "baddbmm",
    "_scaled_dot_product_flash_attention_for_cpu",
    "_scaled_dot_product_flash_attention",
    "_scaled_dot_product_efficient_attention",
)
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
    return {
        "img": torch.randn(1, 1, num_views, 3, h, w, generator=g),
        "ego2img": camera_rig(num_views, hw)[None, None],
        "image_hw": hw,
        "ego2global": pose[None, None],
        "timestamp": torch.tensor([[0.5 * frame]], dtype=torch.float64),
        "frame_valid": torch.ones(1, 1, dtype=torch.bool),
        "scene_start": torch.tensor([frame == 0]),
        "command": torch.tensor([1]),
        "ego_status": torch.tensor([[5.0, 0.0, 0.0, 0.0]]),
    }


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


def end_to_end_ms(
    model: UniTeD, frame: dict, memory, steps: tuple[int, ...], warmup: int, repeats: int
) -> dict[int, float]:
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
        order = steps[r % len(steps) :] + steps[: r % len(steps)]
        for n in order:
            times[n].append(one(n))
        print(
            f"  end-to-end round {r + 1}: " + ", ".join(f"{n} steps {times[n][-1]:.0f}" for n in steps) + " ms",
            flush=True,
        )
    per_round = {n: [t / t1 for t, t1 in zip(times[n], times[steps[0]])] for n in steps[1:]}
    print(
        "  per-round ratios (median): "
        + ", ".join(f"t({n})/t({steps[0]}) {statistics.median(r):.2f}" for n, r in per_round.items()),
        flush=True,
    )
    return {n: statistics.median(v) for n, v in times.items()}


def build(cls, net: str, anchors: dict, **kwargs) -> torch.nn.Module:
    """The network of conf/model/net/<net>.yaml for the current class, a baseline's from its revision's preset
    registry (``from_preset``); both with the 3-frame memory queue that registry gave."""
    if cls is UniTeD:
        return build_network(anchors, net, overrides=["data.n_hist=3"], **kwargs)
    return cls.from_preset(net, anchors=anchors, **kwargs)


def load_baseline(rev: str):
    """The UniTeD class of `src/united/model` at git revision `rev`: the package is copied into a temporary folder
    as `united_baseline_<rev>` with its imports rewritten, so the versions run side by side in this process."""
    files = subprocess.run(
        ["git", "ls-tree", "--name-only", rev, "src/united/model/"],
        cwd=ROOT,
        check=True,
        capture_output=True,
        text=True,
    ).stdout.split()
    if not files:
        raise SystemExit(f"--baseline {rev}: no src/united/model/ at that revision")
    name = "united_baseline_" + re.sub(r"\W", "_", rev)  # one package per revision: several load side by side
    package = Path(tempfile.mkdtemp()) / name
    package.mkdir()
    for file in files:
        text = subprocess.run(
            ["git", "show", f"{rev}:{file}"], cwd=ROOT, check=True, capture_output=True, text=True
        ).stdout
        (package / Path(file).name).write_text(text.replace("united.model", name))
    sys.path.insert(0, str(package.parent))
    return importlib.import_module(f"{name}.united").UniTeD


def matmul_peak_gflops(repeats: int = 5, n: int = 2048) -> float:
    a, b = torch.randn(n, n), torch.randn(n, n)
    a @ b
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        a @ b
        times.append(time.perf_counter() - start)
    return 2 * n**3 / statistics.median(times) / 1e9


def flop_profile(fn) -> dict[str, float]:
    """GFLOP of one call, and of its matmul ops with their profiler self time (s)."""
    with FlopCounterMode(display=False) as counter:
        fn()
    flops = {str(op).split(".")[-1]: f for op, f in counter.get_flop_counts()["Global"].items()}
    with torch.profiler.profile() as prof:
        fn()
    matmul_s = sum(e.self_cpu_time_total for e in prof.key_averages() if e.key.split("::")[-1] in MATMUL_OPS) / 1e6
    return {
        "gflop": counter.get_total_flops() / 1e9,
        "matmul_s": matmul_s,
        "matmul_gflop": sum(f for op, f in flops.items() if op in MATMUL_OPS) / 1e9,
    }


class Rig:
    """One model (current or baseline) with a full memory queue and the prepared frame of the paper benchmark."""

    def __init__(self, cls, hw: tuple[int, int]):
        torch.manual_seed(0)
        self.model = build(cls, "paper", synthetic_anchors(np.random.default_rng(0)), image_hw=hw).eval()
        model, views = self.model, self.model.num_views
        self.memory, self.hw = model.new_memory(), hw
        batch = make_batch(views, hw, 0)
        self.frame = model.frame_inputs(batch, model.extract(batch["img"])[0], 0)
        model.diffusion.set_timesteps(2)
        for i in range(model.queue_len):  # streaming frames fill the queue
            model.predict(make_batch(views, hw, i), self.memory)
        self.current = make_batch(views, hw, model.queue_len)  # the frame after the queue-filling ones
        readout = self.memory.read(self.current["ego2global"][:, -1], self.current["timestamp"][:, -1])
        x = {k: model.prior(k)[None] for k in model.tasks}
        t = torch.full((1,), model.diffusion.infer_start)
        self.step = lambda: model.decode_pass(x, t, self.frame, readout)


def interleaved_ms(fns: dict, warmup: int, repeats: int) -> dict[str, list[float]]:
    for _ in range(warmup):
        for fn in fns.values():
            fn()
    times = {name: [] for name in fns}
    for r in range(repeats):
        for name in list(fns)[r % len(fns) :] + list(fns)[: r % len(fns)]:
            start = time.perf_counter()
            fns[name]()
            times[name].append((time.perf_counter() - start) * 1e3)
        print(
            f"  round {r + 1}: " + ", ".join(f"{n} {t[-1]:.0f}" for n, t in times.items()) + " ms",
            flush=True,
        )
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--image-hw", type=int, nargs=2, default=(352, 640), metavar=("H", "W"))
    parser.add_argument("--warmup", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=None, help="torch.set_num_threads (default: torch's)")
    parser.add_argument("--baseline", default=None, metavar="REV", help="also time the model package of git REV")
    parser.add_argument("--no-end-to-end", action="store_true", help="skip the 1/2/5-step predict latencies")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    hw = tuple(args.image_hw)
    rigs = {"current": Rig(UniTeD, hw)}
    if args.baseline:
        rigs[f"baseline {args.baseline}"] = Rig(load_baseline(args.baseline), hw)
    model = rigs["current"].model
    counts = {t: model.num_anchors(t) for t in model.tasks}
    print(
        f"UniTeD paper preset: {model.num_views} views at {hw[0]}x{hw[1]}, anchors {counts}, "
        f"{sum(p.numel() for p in model.parameters()) / 1e6:.1f} M parameters, {torch.get_num_threads()} threads"
    )

    results, efficiency = {}, {}
    with torch.inference_mode():
        img = rigs["current"].current["img"]
        steps = interleaved_ms(
            {"backbone": lambda: model.extract(img)} | {name: rig.step for name, rig in rigs.items()},
            args.warmup,
            args.repeats,
        )
        backbone_rounds = steps.pop("backbone")
        results["backbone + FPN / frame"] = statistics.median(backbone_rounds)
        for name, times in steps.items():
            results[f"decoder / denoising step ({name})"] = statistics.median(times)
        peak = matmul_peak_gflops()
        for name, rig in rigs.items():
            efficiency[name] = flop_profile(rig.step)
        spatial = model.decoders[0].blocks[0].spatial_attn
        q = torch.randn(1, counts["agent"], model.dim)
        centres = model.anchor("agent")[None, :, :3]  # (1, Na, 3)
        boxes7 = torch.cat([centres, torch.tensor([4.5, 2.0, 1.6, 0.0]).expand(1, counts["agent"], 4)], -1)
        kp = spatial.keypoints["agent"](boxes7, q)  # (1, Na, 7 + learnable, 3)
        results[f"spatial attn, {counts['agent']} agent queries x {kp.shape[2]} kp"] = median_ms(
            "spatial attn", lambda: spatial.deform(q, [kp], rigs["current"].frame["views"]), args.warmup, args.repeats
        )
        end_to_end = {
            name: end_to_end_ms(rig.model, rig.current, rig.memory, (1, 2, 5), args.warmup, args.repeats)
            for name, rig in rigs.items()
            if not args.no_end_to_end
        }

    print(f"\n| quantity | CPU ms (median of {args.repeats}) |\n|---|---|")
    for name, ms in results.items():
        print(f"| {name} | {ms:.1f} |")
    for name, e2e in end_to_end.items():
        for n, ms in e2e.items():
            print(f"| end-to-end frame latency, {n} step{'s' if n > 1 else ''} ({name}) | {ms:.1f} |")
    backbone = results["backbone + FPN / frame"]
    print(f"\nfp32 matmul peak (2048^2, this run): {peak:.0f} GFLOP/s; load average {os.getloadavg()[0]:.1f}")
    for name, times in steps.items():
        ratios = [d / b for d, b in zip(times, backbone_rounds)]
        print(f"decoder step / backbone ({name}): {statistics.median(ratios):.3f} (per-round median)")
    print("\n| decoder step | ms | / backbone | GFLOP | % of peak | matmul GFLOP | matmul % of peak in its own time |")
    print("|---|---|---|---|---|---|---|")
    for name, e in efficiency.items():
        ms = results[f"decoder / denoising step ({name})"]
        print(
            f"| {name} | {ms:.0f} | {ms / backbone:.2f} | {e['gflop']:.1f} | "
            f"{100 * e['gflop'] / (ms / 1e3) / peak:.0f} | {e['matmul_gflop']:.1f} | "
            f"{100 * e['matmul_gflop'] / e['matmul_s'] / peak:.0f} |"
        )
    if args.baseline:
        base = steps[f"baseline {args.baseline}"]
        ratios = [c / b for c, b in zip(steps["current"], base)]
        print(
            f"\ncurrent / baseline decoder step: {statistics.median(steps['current']) / statistics.median(base):.2f}"
            f" (per-round median {statistics.median(ratios):.2f})"
        )
    if not end_to_end:
        return
    print("\n| ratio | " + " | ".join(f"{name} (CPU)" for name in end_to_end) + " | paper (RTX 4090) |")
    print("|---|" + "---|" * len(end_to_end) + "---|")
    for n in (2, 5):
        print(
            f"| t({n})/t(1) | "
            + " | ".join(f"{e[n] / e[1]:.2f}" for e in end_to_end.values())
            + f" | {PAPER_MS[n] / PAPER_MS[1]:.2f} |"
        )


if __name__ == "__main__":
    main()
