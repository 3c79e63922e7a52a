"""Training-step cost of UniTeD per paradigm (Tables 4-6 switches) at the `cpu` preset, and the share of the loss
(Hungarian matching + terms) in it.

For each paradigm: median wall time of forward + backward over `--repeats` runs after one warm-up, the time of
the criterion alone on the same outputs, and the ratio to the full UniTeD setting (unified, diffusion, TTM).
History frames (T - 1) run under no_grad to fill the memory, so memory "off" also skips them.

`--baseline REV [REV ...]` instead times the training step (forward + backward) of the full UniTeD at the CPU
default's geometry (the `cpu` preset with its anchor counts, 6 views at 64x128, batch 8, T = 2) for the working tree
and for the model package of each git revision REV, interleaved round by round in one run (the order rotated every
round), in wall time and in CPU time of the process (steadier when other jobs share the cores).

    .venv/bin/python benchmarks/bench_decoder.py --repeats 3
    .venv/bin/python benchmarks/bench_decoder.py --baseline HEAD~1 --repeats 5
    .venv/bin/python benchmarks/bench_decoder.py --baseline c8be0fb HEAD --repeats 5 --threads 2
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "model"))
from omegaconf import OmegaConf  # noqa: E402
from test_united import COUNTS, make_anchors, make_batch, paradigm_kwargs, paradigm_specs  # noqa: E402

from bench_model import ROOT, build, load_baseline  # noqa: E402
from united.model import UniTeD  # noqa: E402


def median_time(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def cpu_default_batch(batch: int, frames: int, views: int = 6, hw: tuple[int, int] = (64, 128)) -> dict:
    """The test batch at the CPU default's image size, intrinsics scaled with it."""
    out = make_batch(B=batch, T=frames, num_views=views)
    scale = hw[1] / out["image_hw"][1]
    out["img"] = torch.randn(batch, frames, views, 3, *hw, generator=torch.Generator().manual_seed(0))
    out["ego2img"][..., :2, :] *= scale
    out["image_hw"] = hw
    return out


def versus_baseline(revs: list[str], repeats: int, batch: int, frames: int) -> None:
    data = cpu_default_batch(batch, frames)
    counts = dict(OmegaConf.load(ROOT / "conf" / "anchors" / "synthetic.yaml").counts)  # the CPU default's
    steps = {}
    for name, cls in [("current", UniTeD)] + [(f"baseline {rev}", load_baseline(rev)) for rev in revs]:
        torch.manual_seed(0)
        model = build(cls, "cpu", make_anchors(counts))

        def step(model=model):
            model.zero_grad()
            model(data)["loss"].backward()

        step()  # warm-up
        steps[name] = step
    times = {name: [] for name in steps}  # (wall s, CPU s of this process) per round
    for r in range(repeats):
        for name in list(steps)[r % len(steps) :] + list(steps)[: r % len(steps)]:
            start, cpu = time.perf_counter(), time.process_time()
            steps[name]()
            times[name].append((time.perf_counter() - start, time.process_time() - cpu))
        print(f"  round {r + 1}: " + ", ".join(f"{n} {1e3 * t[-1][0]:.0f} ms" for n, t in times.items()), flush=True)
    print(f"cpu preset, anchors {counts}, 6 views 64x128, B={batch}, T={frames}, {torch.get_num_threads()} threads")
    print(f"load average at the end: {' / '.join(f'{x:.1f}' for x in os.getloadavg())}")
    print("| model | train step (ms, median) | steps/s | CPU s / step (median) |\n|---|---|---|---|")
    for name, t in times.items():
        wall, cpu = (statistics.median(x) for x in zip(*t))
        print(f"| {name} | {1e3 * wall:.0f} | {1 / wall:.2f} | {cpu:.2f} |")
    for name in list(times)[1:]:
        for i, unit in enumerate(("wall", "CPU")):
            ratios = [c[i] / b[i] for c, b in zip(times["current"], times[name])]
            print(f"current / {name} ({unit} time): {statistics.median(ratios):.2f} (per-round median)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--batch", type=int, default=None, help="default: 2, or 8 with --baseline")
    parser.add_argument("--frames", type=int, default=None, help="T = n_hist + 1 (default: 4, or 2 with --baseline)")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument(
        "--baseline", nargs="+", default=None, metavar="REV", help="training step vs the model at each git REV"
    )
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    if args.baseline:
        versus_baseline(args.baseline, args.repeats, args.batch or 8, args.frames or 2)
        return
    args.batch, args.frames = args.batch or 2, args.frames or 4
    batch = make_batch(B=args.batch, T=args.frames)
    rows = []
    for name, spec in paradigm_specs().items():
        torch.manual_seed(0)
        kw = paradigm_kwargs(*spec)
        kw["memory_topk"] = {"agent": 4, "map": 2, "plan": 2}
        model = build(UniTeD, "cpu", make_anchors(COUNTS), num_views=2, image_hw=(32, 64), **kw)

        def step():
            model.zero_grad()
            model(batch)["loss"].backward()

        step_s = median_time(step, args.repeats)
        with torch.no_grad():
            t = model.sample_t(args.batch, "cpu")
            frame = model.frame_inputs(batch, model.extract(batch["img"][:, -1:])[0], -1)
            blocks, _ = model.decode_pass(model.clean_or_noisy(args.batch, t), t, frame, None)
        priors = {k: model.anchor(k) for k in model.tasks}
        loss_s = median_time(lambda: model.criterion(blocks, batch, priors), args.repeats)
        rows.append((name, spec, step_s, loss_s))
    ref = dict((r[0], r[2]) for r in rows)["unitd"]  # = Table 4 ID 4
    print(f"cpu preset, C=64, L=2, 2 views 32x64, B={args.batch}, T={args.frames}, threads={args.threads}")
    print(
        "| id | layout | perception | planning | memory | ARS | train step (ms) | loss (ms) | loss share | vs t4_id4 |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name, spec, step_s, loss_s in rows:
        print(
            f"| {name} | {' | '.join(str(s) for s in spec)} | {1e3 * step_s:.0f} | {1e3 * loss_s:.1f} | "
            f"{loss_s / step_s:.2f} | {step_s / ref:.2f} |"
        )


if __name__ == "__main__":
    main()
