"""Drivers of the closed loop: ``act(frame) -> Plan`` every 0.5 s, or None to let the world's privileged
expert (route following, IDM, signals: ``World.step(None)``) drive."""

from __future__ import annotations

from typing import Protocol

import numpy as np

from united.agents import build_agent
from united.closedloop.controller import Plan, waypoint_speed
from united.data.schema import Frame


class Driver(Protocol):
    name: str
    needs_images: bool

    def reset(self) -> None: ...

    def act(self, frame: Frame) -> Plan | None: ...


class ExpertDriver:
    name, needs_images = "expert", False

    def reset(self) -> None:
        pass

    def act(self, frame: Frame) -> None:
        return None


class PlannerDriver:
    """A planner agent of ``united.agents`` (a baseline, or a checkpoint's ``ModelPlanner`` with its streaming
    memory): its plan every frame, followed by the controller; ``reset`` where a route starts."""

    def __init__(self, planner) -> None:
        self.planner, self.name, self.needs_images = planner, planner.name, planner.needs_images

    def reset(self) -> None:
        self.planner.reset()

    def act(self, frame: Frame) -> Plan:
        return self.planner.plan(frame)


class ModelDriver(PlannerDriver):
    """A checkpoint's planner, whose candidates and scores the diagnosis reads after each plan."""

    def info(self, stop_speed: float) -> dict[str, float]:
        """The last plan's candidates: the selected one's score, and the best score among the candidates slower
        than ``stop_speed`` (a stop) and among the others (a go)."""
        out = self.planner.outputs
        scores = out["scores"][0].double().cpu().numpy()
        speeds = np.array([waypoint_speed(c) for c in out["candidates"][0].double().cpu().numpy()])
        stop = speeds < stop_speed
        best = int(scores.argmax())
        return {
            "score": float(scores[best]),
            "stop_score": float(scores[stop].max()) if stop.any() else 0.0,
            "go_score": float(scores[~stop].max()) if (~stop).any() else 0.0,
            "stop_candidates": int(stop.sum()),
        }


def build_driver(agent: str | None = None, ckpt_path: str | None = None, device: str = "cpu") -> Driver:
    if bool(agent) == bool(ckpt_path):
        raise ValueError(
            "united.drive needs exactly one of ckpt_path=PATH or agent=expert|constant_velocity|"
            f"stationary (got agent={agent!r}, ckpt_path={ckpt_path!r})"
        )
    if ckpt_path:
        from united.agents.model import ModelPlanner

        return ModelDriver(ModelPlanner.from_checkpoint(ckpt_path, device))
    return ExpertDriver() if agent == "expert" else PlannerDriver(build_agent(agent))
