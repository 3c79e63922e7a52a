"""Baseline planners with NAVSIM's interface: ``agent.plan(clip) -> (8, 3)`` poses x, y, yaw at 0.5..4 s
in the current rear-axle frame."""

from __future__ import annotations

from typing import Protocol

import numpy as np

from united.data.schema import EGO_FUTURE_STEPS, FRAME_DT, Clip


class Agent(Protocol):
    name: str

    def plan(self, clip: Clip) -> np.ndarray: ...


class ExpertAgent:
    """The logged human trajectory (an upper reference for the metrics)."""

    name = "expert"

    def plan(self, clip: Clip) -> np.ndarray:
        return np.asarray(clip.current.ego_future.poses, np.float64).copy()


class ConstantVelocityAgent:
    """Current speed held along the current heading for 4 s (navsim ConstantVelocityAgent)."""

    name = "constant_velocity"

    def plan(self, clip: Clip) -> np.ndarray:
        speed = float(np.linalg.norm(clip.current.ego.velocity))
        t = np.arange(1, EGO_FUTURE_STEPS + 1) * FRAME_DT
        return np.stack([speed * t, np.zeros_like(t), np.zeros_like(t)], -1)


class StationaryAgent:
    """Stays at the current pose."""

    name = "stationary"

    def plan(self, clip: Clip) -> np.ndarray:
        return np.zeros((EGO_FUTURE_STEPS, 3))


AGENTS: dict[str, type] = {
    "expert": ExpertAgent,
    "constant_velocity": ConstantVelocityAgent,
    "stationary": StationaryAgent,
}


def build_agent(name: str) -> Agent:
    if name not in AGENTS:
        raise KeyError(f"unknown agent {name!r}; available: {sorted(AGENTS)}")
    return AGENTS[name]()
