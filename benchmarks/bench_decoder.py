"""Training-step cost of UniTeD per paradigm (Tables 4-6 switches) at the `cpu` preset, and the share of the loss
(Hungarian matching + terms) in it.

For each paradigm: median wall time of forward + backward over `--repeats` runs after one warm-up, the time of
the criterion alone on the same outputs, and the ratio to the full UniTeD setting (unified, diffusion, TTM).
History frames (T - 1) run under no_grad to fill the memory, so memory "off" also skips them.

    .venv/bin/python benchmarks/bench_decoder.py --repeats 3
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "model"))
from test_united import COUNTS, make_anchors, make_batch, paradigm_kwargs, paradigm_specs  # noqa: E402

from united.model import UniTeD  # noqa: E402


def median_time(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--batch", type=int, default=2)
    parser.add_argument("--frames", type=int, default=4, help="T = n_hist + 1")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    batch = make_batch(B=args.batch, T=args.frames)
    rows = []
    for name, spec in paradigm_specs().items():
        torch.manual_seed(0)
        kw = paradigm_kwargs(*spec)
        kw["memory"]["topk"] = {"agent": 4, "map": 2, "plan": 2}
        model = UniTeD.from_preset("cpu", anchors=make_anchors(COUNTS), num_views=2, image_hw=(32, 64), **kw)

        def step():
            model.zero_grad()
            model(batch)["loss"].backward()

        step_s = median_time(step, args.repeats)
        with torch.no_grad():
            t = model.sample_t(args.batch, "cpu")
            frame = model.frame_inputs(batch, model.extract(batch["img"][:, -1:])[0], -1)
            blocks, _ = model.decode_pass(model.clean_or_noisy(args.batch, t), t, frame, None)
        priors = {k: model.anchor(k) for k in model.plan_tasks}
        loss_s = median_time(lambda: model.criterion(blocks, batch, priors), args.repeats)
        rows.append((name, spec, step_s, loss_s))
    ref = dict((r[0], r[2]) for r in rows)["unitd"]  # = Table 4 ID 4
    print(f"cpu preset, C=64, L=2, 2 views 32x64, B={args.batch}, T={args.frames}, threads={args.threads}")
    print("| id | layout | perception | planning | memory | ARS | train step (ms) | loss (ms) | loss share | vs t4_id4 |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name, spec, step_s, loss_s in rows:
        print(f"| {name} | {' | '.join(str(s) for s in spec)} | {1e3 * step_s:.0f} | {1e3 * loss_s:.1f} | "
              f"{loss_s / step_s:.2f} | {step_s / ref:.2f} |")


if __name__ == "__main__":
    main()
