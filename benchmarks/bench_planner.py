"""Where a trained checkpoint loses PDMS on the synthetic val split: three planners from the same network.

  as evaluated     anchors noised to t_start, DDIM, ARS, best-scoring candidate
  clean start      the same, but denoising starts from the clean anchors: how much the start noise costs
  oracle selection the candidates as evaluated, but the one nearest the logged trajectory is taken: how much
                   the score head's choice costs
and, for reference, the nearest clean anchor itself (no network), the logged (x, y) with the heading derived from
the waypoints as the model's is (what that rule costs a perfect planner), and the baseline planners. The
roughness column is the mean |second difference| of the waypoints (ego origin first) in metres: the logged
trajectories are smooth (~0.1 m); jagged denoiser outputs cost comfort and drivable area.

    .venv/bin/python benchmarks/bench_planner.py logs/train/runs/<run>/checkpoints/last.ckpt
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

import united
from united.agents import build_agent
from united.evaluation import PDMStream
from united.metrics.pdm import score_many
from united.model.matching import nearest_anchor
from united.model.united import yaw_from_waypoints
from united.runtime import build_datamodule

TERMS = ("score", "nc", "dac", "ttc", "ep", "comfort")


def nearest(candidates: torch.Tensor, batch: dict) -> torch.Tensor:
    """(B, N, 8, 2) candidates -> (B, 8, 3) the one nearest the logged plan (the training loss's winner rule)."""
    best = nearest_anchor(candidates, batch["gt_plan"][..., :2], batch["gt_plan_mask"])
    return yaw_from_waypoints(candidates[torch.arange(len(candidates)), best])


def model_plans(net, datamodule, variant: str) -> dict[int, np.ndarray]:
    """sample index -> (8, 3) plan, streaming the val split with a carried memory bank."""
    init_sample = net.diffusion.init_sample
    if variant == "clean start":
        net.diffusion.init_sample = lambda x, generator=None: x
    plans, memory, g = {}, None, torch.Generator().manual_seed(0)
    try:
        for batch in datamodule.val_dataloader():
            pred = net.predict(batch, memory=memory, generator=g)
            memory = pred["memory"]
            traj = nearest(pred["plan"]["candidates"], batch) if variant == "oracle selection" else pred["plan"]["traj"]
            plans.update(zip(batch["sample_index"].tolist(), traj.double().numpy()))
    finally:
        net.diffusion.init_sample = init_sample
    return plans


def anchor_plans(net, datamodule) -> dict[int, np.ndarray]:
    """sample index -> (8, 3) the clean planning anchor nearest the logged plan (no network)."""
    plans = {}
    for batch in datamodule.val_dataloader():
        anchors = net.anchor("plan").expand(len(batch["gt_plan"]), -1, -1, -1)
        plans.update(zip(batch["sample_index"].tolist(), nearest(anchors, batch).double().numpy()))
    return plans


def roughness(plan: np.ndarray) -> float:
    """Mean |second difference| [m] of the (x, y) waypoints with the ego origin prepended."""
    xy = np.vstack([np.zeros((1, 2)), plan[:, :2]])
    return float(np.abs(np.diff(xy, n=2, axis=0)).mean())


def row(name: str, plans: dict[int, np.ndarray], dataset) -> str:
    stream = PDMStream()
    clips = {i: dataset.get_clip(i) for i in sorted(plans)}
    results = score_many([stream.item(clips[i], plans[i]) for i in clips], "v1")
    l2 = np.mean(
        [np.linalg.norm(plans[i][:, :2] - clips[i].current.ego_future.poses[:, :2], axis=-1).mean() for i in clips]
    )
    cells = [f"{np.mean([getattr(r, k) for r in results]):.3f}" for k in TERMS]
    rough = np.mean([roughness(plans[i]) for i in clips])
    return f"| {name} | " + " | ".join(cells) + f" | {l2:.2f} | {rough:.2f} |"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("ckpt")
    args = parser.parse_args()
    system, cfg = united.load_checkpoint(args.ckpt)
    net = system.net.eval()
    datamodule = build_datamodule(cfg, stage="validate")
    dataset = datamodule.val_set
    print(f"{len(dataset)} val clips; NAVSIM v1 PDMS; L2 = mean over the 8 waypoints [m]; roughness [m]\n")
    print("| planner | " + " | ".join(TERMS) + " | L2 | roughness |\n|" + "---|" * (len(TERMS) + 3))
    with torch.no_grad():
        for variant in ("as evaluated", "clean start", "oracle selection"):
            print(row(f"UniTeD, {variant}", model_plans(net, datamodule, variant), dataset), flush=True)
        print(row("nearest clean anchor, no network", anchor_plans(net, datamodule), dataset), flush=True)
    baselines = {
        name: {i: build_agent(name).plan(dataset.get_clip(i)) for i in range(len(dataset))}
        for name in ("constant_velocity", "expert")
    }
    derived = {
        i: yaw_from_waypoints(torch.as_tensor(p[None, :, :2]))[0].numpy() for i, p in baselines["expert"].items()
    }
    print(row("logged (x, y), heading from the waypoints", derived, dataset), flush=True)
    for name, plans in baselines.items():
        print(row(name, plans, dataset), flush=True)


if __name__ == "__main__":
    main()
