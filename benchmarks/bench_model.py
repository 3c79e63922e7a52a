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

Decoder efficiency: the step's FLOPs (torch.utils.flop_counter), the matmul peak of this device in the autocast
dtype (a 2048^2 matmul in the same run), and the matmul ops' own share (profiler self time of addmm / mm / bmm /
SDPA against their FLOPs), all of the eager step. `--baseline REV` builds the model package of git revision REV
beside the working tree's (same seed, same inputs) and times the two decoder steps interleaved, round by round,
with the end-to-end rounds of both. The backbone is timed in the same rounds as the decoder steps, so the step /
backbone ratio is per round.

GPU path: `--device cuda` times with CUDA events after a `torch.cuda.synchronize()` (kernel launches return before
the work ends); `--dtype bfloat16|float16` runs every timed call under `torch.autocast` (weights stay fp32, as
`trainer=gpu`'s bf16-mixed); `--compile` wraps the decoder step (`decode_pass`, every decoder and the TTM) in
`torch.compile` (`--compile-backbone` the backbone too) and reports the first call, which compiles, apart from the
steady state; `--train-memory` runs training steps (forward, backward, AdamW) at the paper's per-GPU batch and
reports their time and, on CUDA, the peak allocated memory. `--cuda-graphs` (CUDA only) compiles with
mode="reduce-overhead": the spatial attention gathers only the S valid (view, keypoint) samples, S =
`valid.nonzero()` changes with the noisy anchors at every step and frame and needs a device-to-host copy, so the
denoising loop cannot be one CUDA graph; Inductor graphs the fixed-shape partitions around the S-dependent ops
(graph partition with `cudagraph_skip_dynamic_graphs`) and the script prints how many graphs it skipped.

    .venv/bin/python benchmarks/bench_model.py --image-hw 176 320 --repeats 5
    .venv/bin/python benchmarks/bench_model.py --baseline HEAD~1 --repeats 5
    .venv/bin/python benchmarks/bench_model.py --device cuda --dtype bfloat16 --compile --repeats 20 --warmup 3
    .venv/bin/python benchmarks/bench_model.py --device cuda --dtype bfloat16 --train-memory --no-end-to-end
    .venv/bin/python benchmarks/bench_model.py --net cpu --image-hw 64 128 --dtype bfloat16 --compile  # CPU smoke
"""

from __future__ import annotations

import argparse
import functools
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
from omegaconf import OmegaConf
from torch._dynamo.utils import counters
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
    "_scaled_dot_product_cudnn_attention",
)
PAPER_MS = {1: 95.6, 2: 155.3, 5: 341.5}  # UniTeD paper, RTX 4090, frame latency per number of steps
# issue 17's GPU targets on one H100: a 2-step frame within the paper's 1-step 4090 figure, and an extra step at a
# quarter of the paper's ~60 ms per step
TARGET_MS = {"2-step frame": 95.0, "extra step": 15.0}
DTYPES = {"float32": torch.float32, "bfloat16": torch.bfloat16, "float16": torch.float16}
ANCHORS = {"paper": "synthetic_paper", "cpu": "synthetic"}  # conf/anchors group whose counts each network uses
# conf/setting/paper.yaml: total batch 64 over trainer=ddp's 8 GPUs, clips of n_hist = 3 history frames + 1
PAPER_BATCH_PER_GPU, PAPER_CLIP_FRAMES = 8, 4


def synthetic_anchors(rng: np.random.Generator, counts: dict[str, int]) -> dict[str, np.ndarray]:
    """Anchor priors with the given counts and plausible magnitudes (their values do not change the cost)."""
    n_a, n_m, n_p = counts["agent"], counts["map"], counts["plan"]
    agent = np.zeros((n_a, 11), np.float32)
    agent[:, :2] = rng.uniform(-50, 50, (n_a, 2))
    agent[:, 3:6] = np.log([2.0, 4.5, 1.6])
    agent[:, 7] = 1.0  # cos yaw
    centres = rng.uniform(-30, 30, (n_m, 1, 2))
    line = np.stack([np.zeros(20), np.linspace(-4, 4, 20)], -1)[None]
    plan = np.cumsum(np.tile([[5.0, 0.0]], (n_p, 8, 1)) + rng.normal(0, 0.5, (n_p, 8, 2)), axis=1)
    return {"agent": agent, "map": (centres + line).astype(np.float32), "plan": plan.astype(np.float32)}


def anchor_counts(net: str) -> dict[str, int]:
    return dict(OmegaConf.load(ROOT / "conf" / "anchors" / f"{ANCHORS[net]}.yaml").counts)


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


def to_device(batch: dict, device: torch.device) -> dict:
    return {k: v.to(device) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}


def make_batch(num_views: int, hw: tuple[int, int], frame: int, device: torch.device | str = "cpu") -> dict:
    h, w = hw
    g = torch.Generator().manual_seed(frame)
    pose = torch.eye(4, dtype=torch.float64)
    pose[0, 3] = 2.5 * frame  # driving forward at 5 m/s
    batch = {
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
    return to_device(batch, torch.device(device))


def training_batch(batch: int, frames: int, num_views: int, hw: tuple[int, int], device: torch.device) -> dict:
    """The unit tests' training batch (5 agents, 4 map elements, GT of every task) with B clips of `frames` frames
    at `hw` and this benchmark's camera rig: the footprint is that of the images, features and queries."""
    sys.path.insert(0, str(ROOT / "tests" / "model"))
    from test_united import make_batch as test_batch

    out = test_batch(B=batch, T=frames, num_views=num_views)
    out["img"] = torch.randn(batch, frames, num_views, 3, *hw, generator=torch.Generator().manual_seed(0))
    out["ego2img"] = camera_rig(num_views, hw).expand(batch, frames, -1, -1, -1).clone()
    out["image_hw"] = hw
    return to_device(out, device)


def autocast(device: torch.device, dtype: torch.dtype):
    """Mixed precision as Lightning's bf16-mixed / 16-mixed: autocast casts the activations, the weights stay fp32."""
    return torch.autocast(device.type, dtype=dtype, enabled=dtype != torch.float32)


def elapsed_ms(fn, device: torch.device) -> float:
    """Milliseconds from the call to the end of its device work: CUDA events around it after a synchronize (the
    call returns when its kernels are queued), the wall clock elsewhere."""
    if device.type != "cuda":
        start = time.perf_counter()
        fn()
        return (time.perf_counter() - start) * 1e3
    torch.cuda.synchronize(device)
    start, end = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
    start.record()
    fn()
    end.record()
    end.synchronize()
    return start.elapsed_time(end)


def median_ms(name: str, fn, warmup: int, repeats: int, device: torch.device) -> float:
    for _ in range(warmup):
        fn()
    times = [elapsed_ms(fn, device) for _ in range(repeats)]
    print(f"  {name}: runs {', '.join(f'{t:.1f}' for t in times)} ms", flush=True)  # progress on slow CPUs
    return statistics.median(times)


def end_to_end_ms(
    model: UniTeD, frame: dict, memory, steps: tuple[int, ...], warmup: int, repeats: int, device: torch.device
) -> dict[int, float]:
    """Median ms of ``model.predict(frame, memory)`` per number of DDIM steps; rounds interleave the step counts
    (order rotated each round). The memory queue is full, so each call reads and pushes the same amount."""

    def one(n: int) -> float:
        model.diffusion.set_timesteps(n)  # outside the timed region
        return elapsed_ms(lambda: model.predict(frame, memory), device)

    for _ in range(warmup):
        for n in steps:
            one(n)
    times: dict[int, list[float]] = {n: [] for n in steps}
    for r in range(repeats):
        order = steps[r % len(steps) :] + steps[: r % len(steps)]
        for n in order:
            times[n].append(one(n))
        print(
            f"  end-to-end round {r + 1}: " + ", ".join(f"{n} steps {times[n][-1]:.1f}" for n in steps) + " ms",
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


def matmul_peak_gflops(device: torch.device, dtype: torch.dtype, repeats: int = 5, n: int = 2048) -> float:
    a, b = torch.randn(n, n, device=device, dtype=dtype), torch.randn(n, n, device=device, dtype=dtype)
    a @ b
    ms = statistics.median(elapsed_ms(lambda: a @ b, device) for _ in range(repeats))
    return 2 * n**3 / ms / 1e6


def flop_profile(fn, device: torch.device) -> dict[str, float]:
    """GFLOP of one call, and of its matmul ops with their profiler self time (s) on the device that ran them."""
    with FlopCounterMode(display=False) as counter:
        fn()
    flops = {str(op).split(".")[-1]: f for op, f in counter.get_flop_counts()["Global"].items()}
    with torch.profiler.profile() as prof:
        fn()
    cuda = device.type == "cuda"
    matmul_us = sum(
        e.self_device_time_total if cuda else e.self_cpu_time_total
        for e in prof.key_averages()
        if e.key.split("::")[-1] in MATMUL_OPS
    )
    return {
        "gflop": counter.get_total_flops() / 1e9,
        "matmul_s": matmul_us / 1e6,
        "matmul_gflop": sum(f for op, f in flops.items() if op in MATMUL_OPS) / 1e9,
    }


def configure_compile(cuda_graphs: bool) -> str:
    """torch.compile settings of this benchmark -> the mode. The spatial attention's `nonzero` (and the
    tensor-counted `repeat_interleave` of the decoder and the attention) have data-dependent output shapes, each a
    graph break by default; captured, their sizes are unbacked symbols and a new valid-sample count S compiles
    nothing new. With CUDA graphs, the ops that depend on S stay outside the graphs (Inductor's graph partition)."""
    torch._dynamo.config.capture_dynamic_output_shape_ops = True
    if not cuda_graphs:
        return "default"
    torch._inductor.config.triton.cudagraph_skip_dynamic_graphs = True
    return "reduce-overhead"


def compile_report() -> str:
    """What torch.compile made of the compiled calls so far: graphs, graph breaks by reason, skipped CUDA graphs."""
    breaks = counters["graph_break"]
    reasons = "; ".join(f"{n}x {reason.splitlines()[0]}" for reason, n in breaks.items()) or "none"
    skips = counters["inductor"].get("cudagraph_skips", 0)
    return (
        f"{counters['stats'].get('unique_graphs', 0)} graphs, {sum(breaks.values())} graph breaks ({reasons}), "
        f"{skips} CUDA graph skips"
    )


class Rig:
    """One model (current or baseline) with a full memory queue and the prepared frame of the benchmark.
    `step` is one denoising pass of every decoder on fixed inputs (compiled after `compile`), `eager_step` the same
    without torch.compile; `kwargs` override the network's options (a tiny model for the tests)."""

    def __init__(self, cls, hw: tuple[int, int], net: str = "paper", device: torch.device | str = "cpu", **kwargs):
        self.device = device = torch.device(device)
        torch.manual_seed(0)
        anchors = synthetic_anchors(np.random.default_rng(0), anchor_counts(net))
        self.model = model = build(cls, net, anchors, image_hw=hw, **kwargs).eval().to(device)
        views = model.num_views
        self.memory, self.hw = model.new_memory(), hw
        with torch.inference_mode():
            batch = make_batch(views, hw, 0, device)
            self.frame = model.frame_inputs(batch, model.extract(batch["img"])[0], 0)
            model.diffusion.set_timesteps(2)
            for i in range(model.queue_len):  # streaming frames fill the queue
                model.predict(make_batch(views, hw, i, device), self.memory)
            self.current = make_batch(views, hw, model.queue_len, device)  # the frame after the queue-filling ones
            self.readout = self.memory.read(self.current["ego2global"][:, -1], self.current["timestamp"][:, -1])
            self.x = {k: model.prior(k)[None] for k in model.tasks}
            self.t = torch.full((1,), model.diffusion.infer_start, device=device)
        self.eager_step = self._step_of(model.decode_pass)
        self.step = self.eager_step

    def _step_of(self, decode_pass):
        return lambda: decode_pass(self.x, self.t, self.frame, self.readout)

    def compile(self, mode: str = "default", backbone: bool = False, backend: str = "inductor") -> None:
        """torch.compile the decoder step (predict calls it through the instance attribute) and optionally the
        backbone; the first calls compile."""
        options = {"backend": backend} | ({"mode": mode} if backend == "inductor" else {})  # modes are Inductor's
        self.model.decode_pass = torch.compile(self.model.decode_pass, **options)
        if backbone:
            self.model.backbone.compile(**options)
        self.step = self._step_of(self.model.decode_pass)


def train_step_stats(model: torch.nn.Module, batch: dict, dtype: torch.dtype, steps: int = 2) -> dict[str, float]:
    """Training steps (forward under autocast, backward, AdamW as the paper) -> the last step's ms and, on CUDA,
    the peak memory allocated during it (GiB); the first step allocates the gradients and optimizer states."""
    device = next(model.parameters()).device
    model.train()
    optimizer = torch.optim.AdamW(model.parameters(), lr=4e-4)

    def step():
        optimizer.zero_grad(set_to_none=True)
        with autocast(device, dtype):
            loss = model(batch)["loss"]
        loss.backward()
        optimizer.step()

    out = {}
    for _ in range(steps):
        if device.type == "cuda":
            torch.cuda.reset_peak_memory_stats(device)
        out["ms"] = elapsed_ms(step, device)
        if device.type == "cuda":
            out["peak_gib"] = torch.cuda.max_memory_allocated(device) / 2**30
    model.eval()
    return out


def train_stats(args: argparse.Namespace, device: torch.device, dtype: torch.dtype) -> dict[str, float]:
    """`train_step_stats` of a fresh eager network at the benchmark's size, freed afterwards."""
    torch.manual_seed(0)
    anchors = synthetic_anchors(np.random.default_rng(0), anchor_counts(args.net))
    model = build(UniTeD, args.net, anchors, image_hw=tuple(args.image_hw)).to(device)
    batch = training_batch(args.train_batch, args.train_frames, model.num_views, tuple(args.image_hw), device)
    stats = train_step_stats(model, batch, dtype)
    del model, batch
    if device.type == "cuda":
        torch.cuda.empty_cache()
    return stats


def check_device(args: argparse.Namespace) -> torch.device:
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise SystemExit(f"--device {args.device}: CUDA is not available here (torch {torch.__version__})")
    if args.cuda_graphs and device.type != "cuda":
        raise SystemExit("--cuda-graphs needs --device cuda (CUDA graphs replay CUDA kernels only)")
    if args.cuda_graphs and args.compile_backend != "inductor":
        raise SystemExit(f"--cuda-graphs needs --compile-backend inductor, got {args.compile_backend!r}")
    if args.cuda_graphs and not args.compile:
        raise SystemExit("--cuda-graphs needs --compile (the graphs come from torch.compile's reduce-overhead mode)")
    return device


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--net", choices=sorted(ANCHORS), default="paper", help="conf/model/net network (cpu: tiny)")
    parser.add_argument("--image-hw", type=int, nargs=2, default=(352, 640), metavar=("H", "W"))
    parser.add_argument("--warmup", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=None, help="torch.set_num_threads (default: torch's)")
    parser.add_argument("--baseline", default=None, metavar="REV", help="also time the model package of git REV")
    parser.add_argument("--no-end-to-end", action="store_true", help="skip the 1/2/5-step predict latencies")
    parser.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N")
    parser.add_argument("--dtype", choices=sorted(DTYPES), default="float32", help="torch.autocast dtype")
    parser.add_argument("--compile", action="store_true", help="torch.compile the decoder step")
    parser.add_argument("--compile-backbone", action="store_true", help="with --compile: the backbone too")
    parser.add_argument("--cuda-graphs", action="store_true", help="with --compile: mode='reduce-overhead'")
    parser.add_argument(
        "--compile-backend", default="inductor", help="torch.compile backend (aot_eager: graph capture without codegen)"
    )
    parser.add_argument("--train-memory", action="store_true", help="time a training step, its peak CUDA memory")
    parser.add_argument("--train-batch", type=int, default=PAPER_BATCH_PER_GPU, help="clips per training step")
    parser.add_argument("--train-frames", type=int, default=PAPER_CLIP_FRAMES, help="frames per training clip")
    return parser.parse_args(argv)


def main(argv=None) -> None:
    args = parse_args(argv)
    device, dtype = check_device(args), DTYPES[args.dtype]
    if args.threads:
        torch.set_num_threads(args.threads)
    hw = tuple(args.image_hw)
    rigs = {"current": Rig(UniTeD, hw, args.net, device)}
    if args.baseline:
        rigs[f"baseline {args.baseline}"] = Rig(load_baseline(args.baseline), hw, args.net, device)
    model = rigs["current"].model
    counts = {t: model.num_anchors(t) for t in model.tasks}
    train = train_stats(args, device, dtype) if args.train_memory else {}  # before the rigs: its own peak
    where = torch.cuda.get_device_name(device) if device.type == "cuda" else f"CPU, {torch.get_num_threads()} thread(s)"
    print(
        f"UniTeD {args.net} network: {model.num_views} views at {hw[0]}x{hw[1]}, anchors {counts}, "
        f"{sum(p.numel() for p in model.parameters()) / 1e6:.1f} M parameters; {where}; autocast {args.dtype}; "
        f"torch {torch.__version__}"
    )

    results, efficiency, compiled = {}, {}, {}
    with torch.inference_mode(), autocast(device, dtype):
        if args.compile:
            mode = configure_compile(args.cuda_graphs)
            for rig_name, rig in rigs.items():
                rig.compile(mode, args.compile_backbone, args.compile_backend)
                compiled[f"decoder step ({rig_name}), first call"] = elapsed_ms(rig.step, device)
                # a new frame through the compiled step: it compiled the decoder again before commit d0e4d7a
                predict = functools.partial(rig.model.predict, rig.current, rig.memory)
                compiled[f"predict ({rig_name}), first call after the step"] = elapsed_ms(predict, device)
                if args.compile_backbone:
                    img = rig.current["img"]
                    compiled[f"backbone ({rig_name}), first call"] = elapsed_ms(lambda: rig.model.extract(img), device)
        img = rigs["current"].current["img"]
        steps = interleaved_ms(
            {"backbone": lambda: model.extract(img)} | {name: rig.step for name, rig in rigs.items()},
            args.warmup,
            args.repeats,
            device,
        )
        backbone_rounds = steps.pop("backbone")
        results["backbone + FPN / frame"] = statistics.median(backbone_rounds)
        for name, times in steps.items():
            results[f"decoder / denoising step ({name})"] = statistics.median(times)
        peak = matmul_peak_gflops(device, dtype)
        for name, rig in rigs.items():
            efficiency[name] = flop_profile(rig.eager_step, device)
        spatial = model.decoders[0].blocks[0].spatial_attn
        q = torch.randn(1, counts["agent"], model.dim, device=device)
        centres = model.anchor("agent")[None, :, :3]  # (1, Na, 3)
        box = torch.tensor([4.5, 2.0, 1.6, 0.0], device=device)
        kp = spatial.keypoints["agent"](torch.cat([centres, box.expand(1, counts["agent"], 4)], -1), q)
        results[f"spatial attn, {counts['agent']} agent queries x {kp.shape[2]} kp"] = median_ms(
            "spatial attn",
            lambda: spatial.deform(q, [kp], rigs["current"].frame["views"]),
            args.warmup,
            args.repeats,
            device,
        )
        end_to_end = {
            name: end_to_end_ms(rig.model, rig.current, rig.memory, (1, 2, 5), args.warmup, args.repeats, device)
            for name, rig in rigs.items()
            if not args.no_end_to_end
        }

    unit = "CUDA-event" if device.type == "cuda" else "CPU"
    print(f"\n| quantity | {unit} ms (median of {args.repeats}) |\n|---|---|")
    for name, ms in results.items():
        print(f"| {name} | {ms:.1f} |")
    for name, e2e in end_to_end.items():
        for n, ms in e2e.items():
            print(f"| end-to-end frame latency, {n} step{'s' if n > 1 else ''} ({name}) | {ms:.1f} |")
    if compiled:
        print(f"\ntorch.compile ({compile_report()}); the first calls include compiling:")
        for name, ms in compiled.items():
            print(f"  {name}: {ms / 1e3:.1f} s")
    if args.cuda_graphs:
        print(
            "CUDA graphs: the valid-sample count S of every spatial attention (valid.nonzero()) is data-dependent,"
            " so only the fixed-shape partitions around it are graphed"
        )
    if train:
        memory = f", peak allocated {train['peak_gib']:.2f} GiB" if "peak_gib" in train else " (peak memory: CUDA only)"
        print(
            f"\ntraining step (B={args.train_batch} clips of {args.train_frames} frames, forward + backward + AdamW, "
            f"autocast {args.dtype}): {train['ms']:.1f} ms{memory}"
        )
    backbone = results["backbone + FPN / frame"]
    print(f"\n{args.dtype} matmul peak (2048^2, this run): {peak:.0f} GFLOP/s; load average {os.getloadavg()[0]:.1f}")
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
            f"{100 * e['matmul_gflop'] / max(e['matmul_s'], 1e-9) / peak:.0f} |"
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
    print("\n| ratio | " + " | ".join(f"{name} ({unit})" for name in end_to_end) + " | paper (RTX 4090) |")
    print("|---|" + "---|" * len(end_to_end) + "---|")
    for n in (2, 5):
        print(
            f"| t({n})/t(1) | "
            + " | ".join(f"{e[n] / e[1]:.2f}" for e in end_to_end.values())
            + f" | {PAPER_MS[n] / PAPER_MS[1]:.2f} |"
        )
    print_targets(end_to_end["current"], where)


def print_targets(e2e: dict[int, float], device_name: str) -> None:
    """The measured frame and per-step costs beside issue 17's one-H100 targets (met only on such a card)."""
    per_step = {"t(2) - t(1)": e2e[2] - e2e[1], "(t(5) - t(1)) / 4": (e2e[5] - e2e[1]) / 4}
    print(f"\ntargets (one H100) beside this run ({device_name}):")
    print(f"  2-step frame: {e2e[2]:.1f} ms (target <= {TARGET_MS['2-step frame']:.0f} ms)")
    for label, ms in per_step.items():
        print(f"  extra step, {label}: {ms:.1f} ms (target <= {TARGET_MS['extra step']:.0f} ms)")


def interleaved_ms(fns: dict, warmup: int, repeats: int, device: torch.device) -> dict[str, list[float]]:
    for _ in range(warmup):
        for fn in fns.values():
            fn()
    times = {name: [] for name in fns}
    for r in range(repeats):
        for name in list(fns)[r % len(fns) :] + list(fns)[: r % len(fns)]:
            times[name].append(elapsed_ms(fns[name], device))
        print(
            f"  round {r + 1}: " + ", ".join(f"{n} {t[-1]:.1f}" for n, t in times.items()) + " ms",
            flush=True,
        )
    return times


if __name__ == "__main__":
    main()
