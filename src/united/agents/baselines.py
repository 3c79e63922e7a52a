"""Baseline planner agents (navsim's ``ConstantVelocityAgent`` and kin): stateless, from the ego state or the log
of the current frame alone; ``trajectory(frame) -> (8, 3)`` poses x, y, yaw at 0.5..4 s in the rear-axle frame."""

from __future__ import annotations

import numpy as np

from united.agents.base import PlannerAgent
from united.closedloop.controller import Plan
from united.data.schema import EGO_FUTURE_STEPS, FRAME_DT, Frame


class BaselineAgent:
    """A ``PlannerAgent`` without state or images: subclasses give ``name`` and ``trajectory``."""

    name = ""
    needs_images = False

    def reset(self) -> None:
        """Nothing carries from frame to frame."""

    def plan(self, frame: Frame) -> Plan:
        return Plan(self.trajectory(frame))

    def trajectory(self, frame: Frame) -> np.ndarray:
        raise NotImplementedError


class ExpertAgent(BaselineAgent):
    """The logged human trajectory (an upper reference for the metrics)."""

    name = "expert"

    def trajectory(self, frame: Frame) -> np.ndarray:
        return np.asarray(frame.ego_future.poses, np.float64).copy()


class ConstantVelocityAgent(BaselineAgent):
    """Current speed held along the current heading for 4 s (navsim ConstantVelocityAgent)."""

    name = "constant_velocity"

    def trajectory(self, frame: Frame) -> np.ndarray:
        speed = float(np.linalg.norm(frame.ego.velocity))
        t = np.arange(1, EGO_FUTURE_STEPS + 1) * FRAME_DT
        return np.stack([speed * t, np.zeros_like(t), np.zeros_like(t)], -1)


class StationaryAgent(BaselineAgent):
    """Stays at the current pose."""

    name = "stationary"

    def trajectory(self, frame: Frame) -> np.ndarray:
        return np.zeros((EGO_FUTURE_STEPS, 3))


AGENTS: dict[str, type[BaselineAgent]] = {
    "expert": ExpertAgent,
    "constant_velocity": ConstantVelocityAgent,
    "stationary": StationaryAgent,
}


def build_agent(name: str) -> PlannerAgent:
    """The baseline planner agent ``name`` (a checkpoint's is ``united.agents.model.ModelPlanner``)."""
    if name not in AGENTS:
        raise KeyError(f"unknown agent {name!r}; available: {sorted(AGENTS)}")
    return AGENTS[name]()
