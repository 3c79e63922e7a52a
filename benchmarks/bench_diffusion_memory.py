"""CPU cost of the diffusion-side pieces per frame at the paper's sizes (900 agent / 100 map / 24 plan anchors).

Run: .venv/bin/python benchmarks/bench_diffusion_memory.py
"""

import time
from pathlib import Path

import hydra
import torch
from omegaconf import OmegaConf

from united.model.ars import AnchorRefresh
from united.model.tasks import TASKS
from united.model.temporal import MemoryBank, TemporalTransition

C, B, REPEATS = 256, 1, 50
N = {"agent": (900, (11,)), "map": (100, (20, 2)), "plan": (24, (8, 2))}
CONF = Path(__file__).resolve().parents[1] / "conf"


def timed(fn) -> float:
    fn()  # warm-up
    start = time.perf_counter()
    for _ in range(REPEATS):
        fn()
    return (time.perf_counter() - start) / REPEATS * 1e3


def main() -> None:
    torch.manual_seed(0)
    torch.set_num_threads(1)
    tau = OmegaConf.load(CONF / "ars" / "paper.yaml")
    diffusion = hydra.utils.instantiate(OmegaConf.load(CONF / "diffusion" / "truncated.yaml"))
    ars = AnchorRefresh({k: tau[TASKS[k].ars_key] for k in N})
    x = {k: torch.randn(B, n, *s).flatten(2) for k, (n, s) in N.items()}

    def denoise():  # both ARS steps [10 -> 0 -> clean] for every task
        for t in diffusion.timesteps:
            for task, x_t in x.items():
                ars.step(diffusion, x_t, x_t, torch.rand(x_t.shape[:2]), x_t, t, diffusion.prev_timestep(t), task)

    topk = OmegaConf.load(CONF / "model" / "net" / "paper.yaml").memory_topk
    bank = MemoryBank(C, {k: topk[k] for k in N}, {k: s for k, (_, s) in N.items()}, 3, "ttm", ("agent",), 0.5)
    queries = {k: torch.randn(B, n, C) for k, (n, _) in N.items()}
    anchors = {k: torch.randn(B, n, *s) for k, (n, s) in N.items()}
    scores = {k: torch.rand(B, n) for k, (n, _) in N.items()}
    pose, now = torch.eye(4, dtype=torch.float64)[None], torch.zeros(B, dtype=torch.float64)
    for _ in range(3):
        bank.push(queries, anchors, scores, torch.full((B,), 10.0), now, pose)

    def push_read():
        bank.push(queries, anchors, scores, torch.full((B,), 10.0), now, pose)
        return bank.read(pose, now + 0.5)

    readout, ttm = push_read(), TemporalTransition(C)
    with torch.no_grad():
        ttm_ms = timed(lambda: ttm(readout.slot_queries(), readout.t_hist, torch.full((B,), 10.0), readout.dk))
    ars_ms, bank_ms = timed(denoise), timed(push_read)
    print(f"B={B}, C={C}, 1 thread, mean of {REPEATS}")
    print(f"ARS + DDIM, 2 steps x 3 tasks: {ars_ms:.3f} ms")
    print(f"MemoryBank push + read (3 slots x {bank.tokens_per_slot} tokens): {bank_ms:.3f} ms")
    print(f"TTM over {readout.queries.shape[1]} history tokens: {ttm_ms:.3f} ms")
    print(f"ratio (bank + TTM) / ARS: {(bank_ms + ttm_ms) / ars_ms:.2f}")


if __name__ == "__main__":
    main()
