"""Where a trained checkpoint loses PDMS on a synthetic split (val by default): four planners from the same network.

  as evaluated     anchors noised to t_start, DDIM, ARS, best-scoring candidate
  clean start      the same, but denoising starts from the clean anchors (``predict(start="clean")``): how much the
                   start noise costs
  oracle selection the candidates as evaluated, but the one nearest the logged trajectory is taken: how much
                   the score head's choice costs
  cameras blanked  as evaluated, every camera image replaced by its mean colour: what the plan owes to the images
and, for reference, the nearest clean anchor itself (no network), the logged (x, y) with the heading derived from
the waypoints as the model's is (what that rule costs a perfect planner), and the baseline planners. Every row is
a planner agent scored by ``evaluate_planner``, the path of ``united.eval``. The roughness column is the mean
|second difference| of the waypoints (ego origin first) in metres: the logged trajectories are smooth (~0.1 m);
jagged denoiser outputs cost comfort and drivable area.

    .venv/bin/python benchmarks/bench_planner.py logs/train/runs/<run>/checkpoints/last.ckpt [--split test] \
        [--planners evaluated,oracle]
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np
import torch

import united
from united.agents import build_agent
from united.agents.model import ModelPlanner
from united.closedloop.controller import Plan
from united.data.schema import Frame
from united.metrics.pdm.evaluate import evaluate_planner
from united.model.matching import nearest_anchor
from united.model.tasks import yaw_from_waypoints
from united.runtime import build_datamodule

TERMS = ("pdms", "nc", "dac", "ttc", "ep", "comfort")


def nearest(candidates: torch.Tensor, frame: Frame) -> np.ndarray:
    """(N, 8, 2) candidates -> (8, 3) the one nearest the frame's logged plan (the training loss's winner rule)."""
    future = frame.ego_future
    gt, mask = torch.as_tensor(future.poses[None, :, :2], dtype=candidates.dtype), torch.as_tensor(future.valid[None])
    best = nearest_anchor(candidates[None], gt, mask)[0]
    return yaw_from_waypoints(candidates[best]).double().numpy()


class Recorded:
    """A planner agent whose plans are kept beside the logged trajectory of their frame, for L2 and roughness."""

    def __init__(self, agent) -> None:
        self.agent, self.name, self.needs_images = agent, agent.name, agent.needs_images
        self.pairs: list[tuple[np.ndarray, np.ndarray]] = []

    def reset(self) -> None:
        self.agent.reset()

    def plan(self, frame: Frame) -> Plan:
        plan = self.agent.plan(frame)
        self.pairs.append((plan.trajectory, frame.ego_future.poses))
        return plan


class OracleSelection(ModelPlanner):
    """The model as evaluated, but of its candidates the one nearest the logged plan."""

    def plan(self, frame: Frame) -> Plan:
        super().plan(frame)
        return Plan(nearest(self.outputs["candidates"][0].cpu(), frame))


class BlankCameras(ModelPlanner):
    """The model as evaluated, every view replaced by a uniform image of its mean colour (no scene content)."""

    def plan(self, frame: Frame) -> Plan:
        images = frame.cameras.images
        blank = np.broadcast_to(images.mean(axis=(1, 2), keepdims=True), images.shape).astype(images.dtype)
        return super().plan(dataclasses.replace(frame, cameras=dataclasses.replace(frame.cameras, images=blank)))


class NearestAnchor:
    """The clean planning anchor nearest the logged plan (no network)."""

    name, needs_images = "nearest anchor", False

    def __init__(self, net) -> None:
        self.anchors = net.anchor("plan").detach().cpu()

    def reset(self) -> None:
        pass

    def plan(self, frame: Frame) -> Plan:
        return Plan(nearest(self.anchors, frame))


class LoggedWaypoints:
    """The logged (x, y) with the heading the model's rule derives from the waypoints."""

    name, needs_images = "logged waypoints", False

    def reset(self) -> None:
        pass

    def plan(self, frame: Frame) -> Plan:
        xy = torch.as_tensor(frame.ego_future.poses[:, :2])
        return Plan(yaw_from_waypoints(xy).numpy())


def roughness(plan: np.ndarray) -> float:
    """Mean |second difference| [m] of the (x, y) waypoints with the ego origin prepended."""
    xy = np.vstack([np.zeros((1, 2)), plan[:, :2]])
    return float(np.abs(np.diff(xy, n=2, axis=0)).mean())


def row(name: str, agent, dataset) -> str:
    torch.manual_seed(0)  # the model's inference noise
    recorded = Recorded(agent)
    scores = evaluate_planner(recorded, dataset, version="v1")
    l2 = np.mean([np.linalg.norm(plan[:, :2] - logged[:, :2], axis=-1).mean() for plan, logged in recorded.pairs])
    rough = np.mean([roughness(plan) for plan, _ in recorded.pairs])
    return f"| {name} | " + " | ".join(f"{scores[k]:.3f}" for k in TERMS) + f" | {l2:.2f} | {rough:.2f} |"


PLANNERS = {  # --planners key: (row name, agent factory of (system, cfg))
    "evaluated": ("UniTeD, as evaluated", lambda system, cfg: ModelPlanner(system, cfg)),
    "clean": ("UniTeD, clean start", lambda system, cfg: ModelPlanner(system, cfg, diffusion_start="clean")),
    "oracle": ("UniTeD, oracle selection", lambda system, cfg: OracleSelection(system, cfg)),
    "blank": ("UniTeD, cameras blanked", lambda system, cfg: BlankCameras(system, cfg)),
    "anchor": ("nearest clean anchor, no network", lambda system, cfg: NearestAnchor(system.net)),
    "logged": ("logged (x, y), heading from the waypoints", lambda system, cfg: LoggedWaypoints()),
    **{name: (name, lambda system, cfg, name=name: build_agent(name)) for name in ("constant_velocity", "expert")},
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("ckpt")
    parser.add_argument("--split", choices=("val", "test"), default="val", help="the checkpoint's world's split")
    parser.add_argument("--planners", default=",".join(PLANNERS), help=f"comma-separated rows of {list(PLANNERS)}")
    args = parser.parse_args()
    keys = args.planners.split(",")
    unknown = sorted(set(keys) - set(PLANNERS))
    if unknown:
        parser.error(f"--planners: unknown {unknown}; choose from {list(PLANNERS)}")
    system, cfg = united.load_checkpoint(args.ckpt)
    stage = "validate" if args.split == "val" else "test"
    dataset = getattr(build_datamodule(cfg, stage=stage), f"{args.split}_set")
    print(f"{len(dataset)} {args.split} clips; NAVSIM v1 PDMS; L2 = mean over the 8 waypoints [m]; roughness [m]\n")
    print("| planner | " + " | ".join(TERMS) + " | L2 | roughness |\n|" + "---|" * (len(TERMS) + 3))
    for key in keys:
        name, make = PLANNERS[key]
        print(row(name, make(system, cfg), dataset), flush=True)


if __name__ == "__main__":
    main()
