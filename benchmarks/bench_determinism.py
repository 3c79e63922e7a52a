"""What ``trainer.deterministic=true`` (the CPU default) costs: training steps/s with and without it, side by side.

Lightning's ``deterministic=True`` is ``torch.use_deterministic_algorithms(True)`` on CPU; this switches that flag
around the same training step of the CPU default (``python -m united.train``'s network, optimiser and batch of 8 at
64x128 on 6 views from the synthetic world; data loading excluded, the batches are loaded first). Rounds interleave
the two settings (the order alternates every round) so machine load affects both alike; the ratio is the median
of the per-round ratios (a pair within one round shares the machine's load of the moment). The load average
before and after is printed: on a shared machine it says how far the absolute figures carry.

    .venv/bin/python benchmarks/bench_determinism.py --rounds 3 --steps 30
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir
from hydra.core.hydra_config import HydraConfig
from omegaconf import open_dict

from united.runtime import build_datamodule, build_system

ROOT = Path(__file__).resolve().parents[1]


def cpu_default(overrides: list[str]):
    with initialize_config_dir(version_base="1.3", config_dir=str(ROOT / "conf")):
        cfg = compose("train", overrides=["data.num_workers=0", *overrides], return_hydra_config=True)
    with open_dict(cfg):
        cfg.hydra.runtime.output_dir = cfg.paths.output_dir = "/tmp/bench_determinism"
        cfg.hydra.job.num = 0
    HydraConfig.instance().set_config(cfg)
    return cfg


def timed_steps(system, optimizer, batches: list[dict], steps: int) -> float:
    """Seconds for ``steps`` optimizer steps (forward, backward, clipping as the trainer, AdamW)."""
    start = time.perf_counter()
    for i in range(steps):
        loss = system.net(batches[i % len(batches)])["loss"]
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(system.parameters(), 25.0)
        optimizer.step()
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--steps", type=int, default=30, help="training steps per setting per round")
    parser.add_argument("--batches", type=int, default=4, help="distinct batches, cycled")
    parser.add_argument("overrides", nargs="*", help="Hydra overrides of the train config")
    args = parser.parse_args()
    cfg = cpu_default(args.overrides)
    datamodule = build_datamodule(cfg)
    loader = iter(datamodule.train_dataloader())
    batches = [next(loader) for _ in range(args.batches)]
    torch.manual_seed(0)
    system = build_system(cfg).train()
    optimizer = torch.optim.AdamW(system.parameters(), lr=cfg.model.optimizer.lr)
    load_before = os.getloadavg()
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads, batch {cfg.data.batch_size} at "
        f"{list(cfg.data.image_hw)}, {args.rounds} rounds x {args.steps} steps per setting"
    )
    for flag in (True, False):  # warm-up: allocator, kernels of both settings
        torch.use_deterministic_algorithms(flag)
        timed_steps(system, optimizer, batches, 2)
    rates: dict[bool, list[float]] = {True: [], False: []}
    for r in range(args.rounds):
        for flag in (True, False) if r % 2 == 0 else (False, True):
            torch.use_deterministic_algorithms(flag)
            rates[flag].append(args.steps / timed_steps(system, optimizer, batches, args.steps))
            print(f"round {r}: deterministic={str(flag).lower():5s} {rates[flag][-1]:.3f} steps/s", flush=True)
    torch.use_deterministic_algorithms(False)
    ratio = statistics.median(t / f for t, f in zip(rates[True], rates[False]))
    print(
        f"median steps/s: deterministic=true {statistics.median(rates[True]):.3f}, "
        f"false {statistics.median(rates[False]):.3f}; per-round true/false, median: {ratio:.3f}"
    )
    print(f"load average (1, 5, 15 min) before {load_before}, after {os.getloadavg()}; {os.cpu_count()} cores")


if __name__ == "__main__":
    main()
