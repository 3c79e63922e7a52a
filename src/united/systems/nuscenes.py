"""nuScenes flavour: perception (detection mAP/NDS, tracking AMOTA/AMOTP, map AP), motion, and open-loop
planning L2 / collision at 1-3 s."""

from __future__ import annotations

from torch import nn

from united.metrics.collection import DetectionMAP, MapAP, MotionMetric, OpenLoopPlanning, TrackingAMOTA
from united.systems.base import DrivingSystem
from united.systems.navsim import update_perception


class NuScenesSystem(DrivingSystem):
    primary_metric = "det"

    def build_metrics(self) -> nn.ModuleDict:
        return nn.ModuleDict(
            {
                "det": DetectionMAP(),
                "tracking": TrackingAMOTA(),
                "map": MapAP(),
                "motion": MotionMetric(),
                "openloop": OpenLoopPlanning(),
            }
        )

    def update_metrics(self, metrics: nn.ModuleDict, batch: dict, pred: dict, stage: str) -> None:
        self.record_plans(batch["token"], pred["plan"]["traj"].detach().cpu().numpy())
        update_perception(metrics, batch, pred)
        metrics["tracking"].update(pred["det"], batch)
        metrics["openloop"].update(pred["plan"]["traj"][:, :6], batch)
