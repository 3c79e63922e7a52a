"""NAVSIM flavour (also the synthetic default): trajectory planning scored by PDMS (v1) or EPDMS (v2), plus
the perception metrics of the jointly decoded agents and map."""

from __future__ import annotations

import torch
from torch import nn

from united.metrics.collection import DetectionMAP, MapAP, MotionMetric, OpenLoopPlanning
from united.metrics.pdm.evaluate import PlanScorer
from united.metrics.pdm.metric import PDMSMetric
from united.systems.base import DrivingSystem


class NavsimSystem(DrivingSystem):
    primary_metric = "pdm"

    def __init__(self, *args, pdm_version: str = "v1", score_workers: int = 1, **kwargs) -> None:
        self.pdm_version = pdm_version
        self.score_workers = score_workers
        super().__init__(*args, **kwargs)
        self.on_evaluation_start()

    def on_evaluation_start(self) -> None:
        # the scorer of united.eval's planner agents (metrics.pdm.evaluate), fed this pass's batch predictions
        self.plan_scorer = PlanScorer(self.pdm_version, self.score_workers)

    def build_metrics(self) -> nn.ModuleDict:
        return nn.ModuleDict(
            {
                "pdm": PDMSMetric(self.pdm_version),
                "det": DetectionMAP(classes="present"),
                "map": MapAP(),
                "motion": MotionMetric(),
                "openloop": OpenLoopPlanning(),
            }
        )

    def update_metrics(self, metrics: nn.ModuleDict, batch: dict, pred: dict, stage: str) -> None:
        trajectories = pred["plan"]["traj"].detach().cpu().double().numpy()  # (B, 8, 3)
        self.record_plans(batch["token"], trajectories)
        dataset = getattr(self.trainer.datamodule, f"{stage}_set")
        clips = [dataset.get_clip(i) for i in batch["sample_index"].tolist()]
        metrics["pdm"].update(batch["token"], self.plan_scorer.score(clips, trajectories))
        update_perception(metrics, batch, pred)
        metrics["openloop"].update(pred["plan"]["traj"][:, :6], batch)


def update_perception(metrics: nn.ModuleDict, batch: dict, pred: dict) -> None:
    """Detection, map and motion metrics of the agent and map queries (shared by every flavour)."""
    det = pred["det"]
    metrics["det"].update({**det, "mask": torch.ones_like(det["scores"], dtype=torch.bool)}, batch)
    metrics["map"].update(pred["map"], batch)
    metrics["motion"].update(det, pred["motion"], batch)
