"""The planner agent interface: "agent" in navsim's and the CARLA leaderboard's sense (the ego's driving policy),
not a detected traffic participant (the ``agent`` perception task)."""

from __future__ import annotations

from typing import Protocol

from united.closedloop.controller import Plan
from united.data.schema import Frame


class PlannerAgent(Protocol):
    """``plan(frame)`` once per frame of a stream (a scene, a route), ``reset()`` before a new stream starts."""

    name: str
    needs_images: bool  # whether ``plan`` reads ``frame.cameras.images`` (evaluation loads them only then)

    def reset(self) -> None: ...

    def plan(self, frame: Frame) -> Plan: ...
