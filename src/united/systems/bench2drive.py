"""Bench2Drive flavour: the decoupled planner (a distance-sampled path and a 3 s trajectory / speed profile),
evaluated open loop (L2 and collision over 3 s, path L2, speed error) plus perception. The closed-loop driving
score comes from ``united.metrics.bench2drive`` on leaderboard records."""

from __future__ import annotations

from torch import nn

from united.metrics.collection import DetectionMAP, MapAP, MotionMetric, OpenLoopPlanning, PathSpeedErrors
from united.systems.base import DrivingSystem
from united.systems.navsim import update_perception


class Bench2DriveSystem(DrivingSystem):
    primary_metric = "openloop"

    def build_metrics(self) -> nn.ModuleDict:
        return nn.ModuleDict(
            {
                "openloop": OpenLoopPlanning(),
                "path_speed": PathSpeedErrors(),
                "det": DetectionMAP(classes="present"),
                "map": MapAP(),
                "motion": MotionMetric(),
            }
        )

    def update_metrics(self, metrics: nn.ModuleDict, batch: dict, pred: dict, stage: str) -> None:
        plan = pred["plan"]
        self.record_plans(batch["token"], plan["traj"].detach().cpu().numpy())
        metrics["openloop"].update(plan["traj"], batch)
        metrics["path_speed"].update(plan["path"], plan["speed"], batch)
        update_perception(metrics, batch, pred)
